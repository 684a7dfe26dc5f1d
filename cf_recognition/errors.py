"""The package's exception: every error a user can cause is a ``CFRecognitionError``.

Subclasses say which stage failed; each message says what is wrong and what to do next.
Causes are chained (``raise ... from err``).
"""


class CFRecognitionError(Exception):
    """Base of every error cf_recognition raises on bad input."""


class FeatureError(CFRecognitionError, ValueError):
    """Wrench/pose arrays that cannot become feature vectors (NaN, zero quaternion, shapes)."""


class ModelFileError(CFRecognitionError):
    """A model file that is missing, corrupt, of another version, or numerically invalid."""


class DatasetError(CFRecognitionError):
    """A recording that cannot be read or turned into a training set."""


class TrainingError(CFRecognitionError, ValueError):
    """Data that cannot be fitted (too few samples for the components, one class, ...)."""


class NotFittedError(TrainingError, AttributeError):
    """An estimator used before ``fit`` (or a load): both ValueError and AttributeError.

    As scikit-learn's ``NotFittedError``, so code written for scikit-learn catches it; a
    ``TrainingError`` too, so code written for this package does.
    """


class OutputError(CFRecognitionError):
    """An output that may not be written (it would replace an input or a file of another
    kind) or could not be written (permission, full disk, name too long); nothing was lost."""
