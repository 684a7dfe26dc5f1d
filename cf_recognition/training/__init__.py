"""How a model is made: the recipe, its steps, the selection and the training call
(docs/architecture.md, "The training layer"). Depends on ``cf_recognition.core`` only; ``io``,
``ros`` and ``cli`` use it."""
from cf_recognition.training.recipe import (
    BIC,
    DEFAULT,
    EM,
    GEOMETRY,
    PAPER,
    RECIPES,
    ContactPoses,
    CrossValidation,
    Features,
    Fixed,
    LoadRamp,
    Recipe,
    RunOffset,
)
from cf_recognition.training.train import RecipeEstimator, fit_classifier, train

__all__ = ['BIC', 'DEFAULT', 'EM', 'GEOMETRY',
           'PAPER', 'RECIPES', 'ContactPoses', 'CrossValidation',
           'Features', 'Fixed', 'LoadRamp', 'Recipe', 'RecipeEstimator', 'RunOffset',
           'fit_classifier', 'train']
