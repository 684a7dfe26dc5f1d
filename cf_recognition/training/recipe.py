"""How a model is trained: one frozen, named value (docs/architecture.md, "The training layer").

A :class:`Recipe` says everything that makes one model differ from another trained on the same
bags: the features (:class:`Features`), the steps that add samples before a fit
(``augment``: :class:`LoadRamp`), the steps that widen each fitted mixture (``widen``:
:class:`RunOffset`, :class:`ContactPoses`), how each CF's mixture is chosen (``selection``:
:class:`CrossValidation`, :class:`BIC` or :class:`Fixed`), the structure, the priors, the
covariance floor, the rejection quantile and the seed. ``cf-recognition train``, ``compare``,
the studies and the Python API all take one; the command line only turns flags into one.

:data:`DEFAULT` is what ``cf-recognition train`` fits without options, :data:`PAPER` the paper's
model (``--preset paper``). A variant is ``DEFAULT.replace(...)`` or
``DEFAULT.without('load_ramp')``; a recipe is stored in every model file (:meth:`to_dict`)
and read back with :meth:`Recipe.from_dict`.

A new step is one frozen dataclass with a unique ``name`` and ``kind``, registered with
:func:`step`, and the method its kind calls (``augment(Zc, cf_index, seed, context)`` -> Zc
with rows added, or ``widen(mixture, n_recordings, cf_index, context, feature)`` -> a
mixture; standardised units, ``context`` a :class:`cf_recognition.training.fit.FitContext`
naming free space and the feature blocks), added to the recipes that use it. A new feature
option is one field of :class:`Features`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from cf_recognition.core.contact_geometry import DEFAULT_CAP_M, DEFAULT_RESOLUTION_M
from cf_recognition.errors import TrainingError

__all__ = ['Recipe', 'EM', 'Features', 'LoadRamp', 'RunOffset', 'ContactPoses', 'CrossValidation',
           'BIC', 'Fixed', 'DEFAULT', 'GEOMETRY', 'PAPER', 'RECIPES', 'DEFAULT_WRENCH_BIAS_STD',
           'DEFAULT_LOAD_RAMP', 'DEFAULT_CONTACT_POSE_SPREAD', 'GUIDED_POSE_OFFSET_STD_M',
           'DEFAULT_REJECTION_QUANTILE',
           'COVARIANCE_TYPES', 'FOLD_SCHEMES', 'CRITERIA', 'STRUCTURES', 'PRIORS', 'step']

COVARIANCE_TYPES = ('full', 'tied', 'diag', 'spherical')
#: how folds are cut with several recordings (training.selection.make_folds)
FOLD_SCHEMES = ('recordings', 'parts', 'both')
CRITERIA = ('csr', 'loglik')
STRUCTURES = ('joint', 'per_signal')
PRIORS = ('uniform', 'empirical')
POSE_FRAMES = ('auto', 'base', 'fixture')
#: what the features are (Features.kind)
FEATURE_KINDS = ('paper', 'contact_geometry')

#: default quantile of a CF's own training log-likelihoods below which a sample is unknown
DEFAULT_REJECTION_QUANTILE = 0.001
#: Standard deviation (force N, torque N m, per axis) of the wrench offset that differs from one
#: run to the next (:class:`RunOffset`). The value is the simulated joint-torque FRI's, as
#: `cf-recognition fri-error` measures it against the true wrench (RMS of the per-run per-CF
#: mean errors) on development runs A 201-205 and B 211-213 (programmed motion): a property of
#: the sensor, chosen by no classifier score. For a real robot, the spread of the wrench it
#: reports at rest in free space over several runs is the figure (docs/architecture.md,
#: "Run-to-run wrench bias").
DEFAULT_WRENCH_BIAS_STD = (0.87, 0.87, 0.87, 0.40, 0.40, 0.40)
#: Share of load-ramp copies added to each contact CF's samples (:class:`LoadRamp`): the share
#: of a contact's samples that lie below 0.9 of its held load where it starts or ends in free
#: space, counted on simulated programmed runs (docs/architecture.md, "Load ramps").
DEFAULT_LOAD_RAMP = 0.1
#: How far beyond its demonstrated poses a contact is expected (:class:`ContactPoses`;
#: docs/architecture.md, "Contact poses", has the model and the development runs that chose it).
DEFAULT_CONTACT_POSE_SPREAD = 1.0

#: Standard deviation (m) of the pose error at the object's vertices that differs from one
#: hand-guided run to the next (:class:`RunOffset` ``distance_std``, ``train
#: --pose-offset-std``). The value is the simulated robot's, as bench/pose_offset.py measures
#: it (the spread across runs of the measured distance of a touching vertex from its plane, per
#: CF and plane) on hand-guided development runs (docs/training.md, "The run-to-run pose
#: offset"): a property of the arm's kinematic calibration in the postures a hand takes, chosen
#: by no classifier score. Between programmed runs the same measurement gives less than the
#: pose's resolution (:data:`DEFAULT_RESOLUTION_M`, which the distances are jittered by), so
#: the geometry recipe widens the distances by nothing more unless told.
GUIDED_POSE_OFFSET_STD_M = 1.36e-4
#: step name -> class, for Recipe.from_dict
STEPS: dict[str, type] = {}


def step(cls):
    """Register a step class under its ``name`` (a class decorator)."""
    name = getattr(cls, 'name', None)
    if not isinstance(name, str) or name in STEPS:
        raise TypeError(f'step {cls.__name__} needs a unique class attribute name')
    STEPS[name] = cls
    return cls


def _number(value, what: str, low: float | None = None, high: float | None = None,
            above: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value):
        raise TrainingError(f'{what} must be a finite number, got {value!r}')
    if (low is not None and value < low) or (high is not None and value > high) or \
            (above is not None and value <= above):
        bounds = (f'> {above:g}' if above is not None else
                  f'in [{low:g}, {high:g}]' if high is not None else f'>= {low:g}')
        raise TrainingError(f'{what} must be {bounds}, got {value!r}')
    return float(value)


def _count(value, what: str, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise TrainingError(f'{what} must be an integer >= {low}, got {value!r}')
    return value


def _choices(values, allowed, what: str) -> tuple:
    values = tuple(values)
    if not values or any(v not in allowed for v in values):
        raise TrainingError(f'{what} must be a non-empty list of {allowed}, got {list(values)}')
    return values


# ------------------------------------------------------------------------------- features
@dataclass(frozen=True)
class Features:
    """How samples become features.

    kind : 'paper' (the wrench and the tool pose, :class:`cf_recognition.core.features.
        FeatureExtractor`) or 'contact_geometry' (the object against the stand's planes and
        the force along their normals, :mod:`cf_recognition.core.contact_geometry`: what the
        CF fixes and another program of the same CFs does not; needs the stand's pose and the
        object's geometry; docs/architecture.md, "Contact geometry").
    pose_frame : 'fixture' (relative to the stand), 'base' (the robot's base frame, the paper)
        or 'auto' (fixture when the training data carries the stand's pose); the contact
        geometry is always relative to the stand.
    object_sides_m : (3,) the box the tool holds, m (contact_geometry).
    tool_to_object : (7,) the box's centre and axes in the tool frame, x y z (m) qx qy qz qw.
    cap_m : a distance beyond this is "far" (contact_geometry).
    resolution_m : the pose's resolution at the object; the training distances are jittered by
        it (a distance beyond the cap is exactly the cap, which no density can be fitted to).
    """

    kind: str = 'paper'
    pose_frame: str = 'auto'
    object_sides_m: tuple[float, ...] = (0.07, 0.07, 0.07)
    tool_to_object: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    cap_m: float = DEFAULT_CAP_M
    resolution_m: float = DEFAULT_RESOLUTION_M

    def __post_init__(self) -> None:
        if self.kind not in FEATURE_KINDS:
            raise TrainingError(f'features kind must be one of {FEATURE_KINDS}, got '
                                f'{self.kind!r}')
        if self.pose_frame not in POSE_FRAMES:
            raise TrainingError(f'pose_frame must be one of {POSE_FRAMES}, got '
                                f'{self.pose_frame!r}')
        for name, n in (('object_sides_m', 3), ('tool_to_object', 7)):
            values = tuple(getattr(self, name))
            if len(values) != n:
                raise TrainingError(f'{name} needs {n} numbers, got {len(values)}')
            object.__setattr__(self, name, tuple(
                _number(v, name, above=0.0) if name == 'object_sides_m' else _number(v, name)
                for v in values))
        _number(self.cap_m, 'cap_m', above=0.0)
        _number(self.resolution_m, 'resolution_m', 0.0)


# -------------------------------------------------------------------------- augmentation
@step
@dataclass(frozen=True)
class LoadRamp:
    """Copies of each contact CF's samples at lower loads (docs/architecture.md, "Load ramps").

    Every contact is made and broken through all loads from none to the one it holds, and a
    demonstration shows that ramp only where it enters the CF from free space. Each CF but free
    space is fitted on its samples plus ``share`` times as many copies of randomly picked ones
    (seeded) whose wrench is moved toward free space's mean wrench by s ~ U(0, 1), the pose
    kept: ``w0 + s (w - w0)``. Inside the cross-validation each fold's training part gets its
    own copies.
    """

    name: ClassVar[str] = 'load_ramp'
    kind: ClassVar[str] = 'augment'
    share: float = DEFAULT_LOAD_RAMP

    def __post_init__(self) -> None:
        _number(self.share, 'load_ramp share', 0.0, 1.0)

    def augment(self, Zc: np.ndarray, cf_index: int, seed: int, context) -> np.ndarray:
        """Zc (one CF's standardised samples) with its copies appended; Zc itself for free
        space. Deterministic in (seed, len(Zc))."""
        n = Zc.shape[0]
        k = int(round(float(self.share) * n))
        if cf_index == context.free_index or k == 0:
            return Zc
        wrench = context.columns('wrench')
        rng = np.random.default_rng([int(seed), n, 2])
        copies = Zc[rng.choice(n, size=k, replace=False)].copy()
        w0 = context.free_mean[wrench]
        copies[:, wrench] = w0 + rng.uniform(0.0, 1.0, (k, 1)) * (copies[:, wrench] - w0)
        return np.concatenate([Zc, copies])


# ----------------------------------------------------------------------------- widening
@step
@dataclass(frozen=True)
class RunOffset:
    """The wrench offset that is constant within a recording and differs between them
    (docs/architecture.md, "Run-to-run wrench bias").

    wrench_std : (6,) standard deviation s per wrench axis (force N, torque N m). A CF's
    mixture fitted on K recordings gets ``diag(2 s**2 / K)`` added to every component's
    wrench block (the next run's offset differs from the mean of the K seen by s**2 (1 + 1/K),
    of which the fit holds (K - 1) / K s**2).
    distance_std : the same for the contact geometry's distances (m): the pose error at the
    object's vertices is constant within a posture and differs between the postures in which
    two runs hold a contact (docs/training.md, "The run-to-run pose offset"). Added, per
    component, to each distance that component holds within the clip (a distance clipped to
    "far" reads the clip whatever the offset), as one shift shared by a plane's distances
    (the pose moves every vertex near a plane alike); only the contact-geometry features have
    distances (0: nothing).
    """

    name: ClassVar[str] = 'run_offset'
    kind: ClassVar[str] = 'widen'
    wrench_std: tuple[float, ...] = DEFAULT_WRENCH_BIAS_STD
    distance_std: float = 0.0

    def __post_init__(self) -> None:
        values = tuple(self.wrench_std)
        if len(values) != 6:
            raise TrainingError(f'run_offset wrench_std needs 6 values (force N, torque N m), '
                                f'got {len(values)}')
        for v in values:
            _number(v, 'run_offset wrench_std', 0.0)
        object.__setattr__(self, 'wrench_std', tuple(float(v) for v in values))
        object.__setattr__(self, 'distance_std',
                           _number(self.distance_std, 'run_offset distance_std', 0.0))

    def widen(self, mix, n_recordings: int, cf_index: int, context, feature=None):
        """``mix`` with ``diag(2 s**2 / K)`` added on the wrench and the distances
        (standardised units); ``feature``: the one signal of a 1-D mixture."""
        if not any(self.wrench_std) and not self.distance_std:
            return mix
        std = np.zeros(context.scale.shape[0])
        wrench = context.columns('wrench')   # the forces only, for the contact geometry
        std[wrench] = self.wrench_std[:len(wrench)]
        add = (std / context.scale) ** 2 * (2.0 / n_recordings)
        if feature is not None:
            return mix.with_added_variance(add[[feature]])   # the distances need the joint
        mix = mix.with_added_variance(add)
        if not self.distance_std:
            return mix
        # a pose offset moves every vertex near a plane alike: per plane and component, a
        # shift shared by the distances the component holds within the clip
        k, d = mix.means_.shape
        extra = np.zeros((k, d, d))
        raw = mix.means_ * context.scale + context.mean
        for name, columns in context.blocks.items():
            if not name.startswith('distance:'):
                continue
            cols = list(columns)
            held = np.abs(raw[:, cols]) < context.distance_cap - self.distance_std  # (k, 3)
            u = np.zeros((k, d))
            u[:, cols] = held * (self.distance_std / context.scale[cols])
            extra += (2.0 / n_recordings) * u[:, :, None] * u[:, None, :]
        return mix.with_added_covariance(extra)


@step
@dataclass(frozen=True)
class ContactPoses:
    """Each contact CF's pose covariance times ``1 + spread``, however many recordings
    (docs/architecture.md, "Contact poses"): a contact is held anywhere along its manifold (a
    face slides on a plane), a demonstration shows only the part its program visits."""

    name: ClassVar[str] = 'contact_poses'
    kind: ClassVar[str] = 'widen'
    spread: float = DEFAULT_CONTACT_POSE_SPREAD

    def __post_init__(self) -> None:
        _number(self.spread, 'contact_poses spread', 0.0)

    def widen(self, mix, n_recordings: int, cf_index: int, context, feature=None):
        """A contact CF's ``mix`` with its pose block times 1 + spread (free space's as it
        is); ``feature``: the one signal of a 1-D mixture."""
        if not self.spread or cf_index == context.free_index:
            return mix
        pose = context.columns('pose')
        if feature is None:
            return mix.with_block_inflated(pose, 1.0 + self.spread)
        return mix.with_block_inflated([0], 1.0 + self.spread) if feature in pose else mix


# ---------------------------------------------------------------------------- selection
@dataclass(frozen=True)
class Fixed:
    """Every CF gets ``n_components`` components of ``covariance_type``: nothing is chosen."""

    method: ClassVar[str] = 'fixed'
    n_components: int = 3
    covariance_type: str = 'full'

    def __post_init__(self) -> None:
        _count(self.n_components, 'n_components')
        _choices([self.covariance_type], COVARIANCE_TYPES, 'covariance_type')


@dataclass(frozen=True)
class BIC:
    """Per CF (and per signal) the number of components in 1..``max_components`` of lowest BIC
    on the training samples."""

    method: ClassVar[str] = 'bic'
    max_components: int = 8
    covariance_type: str = 'full'

    def __post_init__(self) -> None:
        _count(self.max_components, 'max_components')
        _choices([self.covariance_type], COVARIANCE_TYPES, 'covariance_type')


@dataclass(frozen=True)
class CrossValidation:
    """Per CF the mixture of best held-out score among candidates (training.selection).

    The candidates: 1..``max_components`` components of each of ``covariance_types``, each
    with a floor among ``reg_covars`` and an inverse-Wishart prior strength among
    ``prior_strengths``; scored by ``criterion`` ('csr' or 'loglik') on grouped folds:
    ``folds`` with several recordings ('recordings' leaves one out, 'parts' holds out the same
    part of every recording, 'both' scores on the two together), ``time_blocks`` folds with
    one recording, ``guard_s`` of samples dropped on each side of a time-block edge.
    """

    method: ClassVar[str] = 'cv'
    max_components: int = 8
    covariance_types: tuple[str, ...] = ('full', 'diag')
    reg_covars: tuple[float, ...] = (1e-6,)
    prior_strengths: tuple[float, ...] = (0.0, 0.1, 0.3, 1.0)
    criterion: str = 'csr'
    folds: str = 'both'
    time_blocks: int = 3
    guard_s: float = 0.1

    def __post_init__(self) -> None:
        _count(self.max_components, 'max_components')
        object.__setattr__(self, 'covariance_types', _choices(
            self.covariance_types, COVARIANCE_TYPES, 'covariance_types'))
        for name in ('reg_covars', 'prior_strengths'):
            values = tuple(getattr(self, name))
            if not values:
                raise TrainingError(f'{name} must be a non-empty list of numbers >= 0')
            object.__setattr__(self, name, tuple(_number(v, name, 0.0) for v in values))
        _choices([self.criterion], CRITERIA, 'criterion')
        _choices([self.folds], FOLD_SCHEMES, 'folds')
        _count(self.time_blocks, 'time_blocks', 2)
        _number(self.guard_s, 'guard_s', 0.0)

    def guard_samples(self, sample_rate_hz: float) -> int:
        """``guard_s`` in samples at ``sample_rate_hz``."""
        return int(round(self.guard_s * sample_rate_hz))


SELECTIONS: dict[str, type] = {cls.method: cls for cls in (Fixed, BIC, CrossValidation)}


@dataclass(frozen=True)
class EM:
    """How every mixture is fitted: EM stops when the mean log-likelihood changes by less than
    ``tol`` or after ``max_iter`` iterations, best of ``n_init`` k-means starts."""

    tol: float = 1e-3
    max_iter: int = 100
    n_init: int = 1

    def __post_init__(self) -> None:
        _number(self.tol, 'em tol', above=0.0)
        _count(self.max_iter, 'em max_iter')
        _count(self.n_init, 'em n_init')


# -------------------------------------------------------------------------------- recipe
@dataclass(frozen=True)
class Recipe:
    """How a model is trained (see the module docstring). Frozen: variants are new values."""

    name: str
    features: Features = field(default_factory=Features)
    augment: tuple = ()
    widen: tuple = ()
    selection: Any = field(default_factory=CrossValidation)
    structure: str = 'joint'
    priors: str = 'uniform'
    reg_covar: float = 1e-6
    rejection_quantile: float | None = DEFAULT_REJECTION_QUANTILE
    seed: int = 0
    em: EM = field(default_factory=EM)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'augment', tuple(self.augment))
        object.__setattr__(self, 'widen', tuple(self.widen))
        for kind in ('augment', 'widen'):
            names = [s.name for s in getattr(self, kind)]
            for s in getattr(self, kind):
                if getattr(s, 'kind', None) != kind:
                    raise TrainingError(f'{s!r} is not a {kind} step')
            if len(set(names)) != len(names):
                raise TrainingError(f'{kind} steps {names} name one step twice')
        if not isinstance(self.selection, tuple(SELECTIONS.values())):
            raise TrainingError(f'selection must be one of {tuple(SELECTIONS)}, got '
                                f'{self.selection!r}')
        _choices([self.structure], STRUCTURES, 'structure')
        _choices([self.priors], PRIORS, 'priors')
        if self.structure == 'per_signal' and isinstance(self.selection, CrossValidation):
            raise TrainingError("the cross-validation chooses joint mixtures: use structure "
                                "'joint', or selection BIC or Fixed with 'per_signal'")
        _number(self.reg_covar, 'reg_covar', 0.0)
        if self.rejection_quantile is not None:
            _number(self.rejection_quantile, 'rejection_quantile', above=0.0)
            if not self.rejection_quantile < 0.5:
                raise TrainingError(f'rejection_quantile must be None or in (0, 0.5), got '
                                    f'{self.rejection_quantile!r}')
        _count(self.seed, 'seed', 0)

    # -- variants --------------------------------------------------------------------------
    def replace(self, **changes) -> Recipe:
        """A copy with ``changes`` (any field; ``selection`` and steps as values)."""
        return dataclasses.replace(self, **changes)

    def step(self, name: str):
        """The step called ``name`` (None when the recipe has none)."""
        for s in self.augment + self.widen:
            if s.name == name:
                return s
        return None

    def with_step(self, new) -> Recipe:
        """A copy with step ``new`` in place of the step of its name (or appended)."""
        kind = new.kind
        steps = getattr(self, kind)
        if any(s.name == new.name for s in steps):
            steps = tuple(new if s.name == new.name else s for s in steps)
        else:
            steps = steps + (new,)
        return dataclasses.replace(self, **{kind: steps})

    def without(self, *names: str) -> Recipe:
        """A copy without the steps called ``names``."""
        return dataclasses.replace(
            self, augment=tuple(s for s in self.augment if s.name not in names),
            widen=tuple(s for s in self.widen if s.name not in names))

    # -- storage ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-ready: what a model file stores under ``recipe``."""
        def fields(value) -> dict:
            return {f.name: (list(v) if isinstance(v := getattr(value, f.name), tuple) else v)
                    for f in dataclasses.fields(value)}

        return {'name': self.name, 'features': fields(self.features),
                'augment': [{'step': s.name, **fields(s)} for s in self.augment],
                'widen': [{'step': s.name, **fields(s)} for s in self.widen],
                'selection': {'method': self.selection.method, **fields(self.selection)},
                'structure': self.structure, 'priors': self.priors,
                'reg_covar': self.reg_covar, 'rejection_quantile': self.rejection_quantile,
                'seed': self.seed, 'em': fields(self.em)}

    @classmethod
    def from_dict(cls, data: dict) -> Recipe:
        """The recipe :meth:`to_dict` wrote. Raises TrainingError naming what is wrong."""
        if not isinstance(data, dict):
            raise TrainingError(f'a recipe is a mapping, got {type(data).__name__}')

        def build(kinds: dict, entry, key: str, what: str):
            if not isinstance(entry, dict) or entry.get(key) not in kinds:
                raise TrainingError(f'unknown {what} {entry!r}: this cf_recognition knows '
                                    f'{sorted(kinds)}')
            args = {k: (tuple(v) if isinstance(v, list) else v)
                    for k, v in entry.items() if k != key}
            try:
                return kinds[entry[key]](**args)
            except TypeError as err:
                raise TrainingError(f'{what} {entry[key]!r}: {err}') from err

        try:
            return cls(name=str(data['name']),
                       features=Features(**dict(data.get('features') or {})),
                       augment=tuple(build(STEPS, s, 'step', 'step')
                                     for s in data.get('augment', [])),
                       widen=tuple(build(STEPS, s, 'step', 'step')
                                   for s in data.get('widen', [])),
                       selection=build(SELECTIONS, data['selection'], 'method', 'selection'),
                       structure=data.get('structure', 'joint'),
                       priors=data.get('priors', 'uniform'),
                       reg_covar=data.get('reg_covar', 1e-6),
                       rejection_quantile=data.get('rejection_quantile'),
                       seed=data.get('seed', 0), em=EM(**dict(data.get('em') or {})))
        except (KeyError, TypeError) as err:
            raise TrainingError(f'not a recipe ({type(err).__name__}: {err})') from err


#: what ``cf-recognition train`` fits without options: per CF a cross-validated choice of
#: components, covariance type and prior strength; load-ramp copies; the run-to-run wrench
#: offset and the contact poses widened
DEFAULT = Recipe('default', augment=(LoadRamp(),), widen=(RunOffset(), ContactPoses()),
                 selection=CrossValidation())
#: the paper's model: three full-covariance components per CF, fixed, nothing added or widened
PAPER = Recipe('paper', selection=Fixed(3, 'full'))
#: the contact-geometry features (docs/architecture.md, "Contact geometry") under the
#: default's selection and run-offset widening (on the forces): a contact
#: read by what the CF fixes, not by where the demonstration held it; no pose to widen, and
#: the loads of another program the features' forces do not need copies for on the studied
#: programs. ``cf-recognition train`` fits it when the object is stated.
GEOMETRY = Recipe('geometry', features=Features(kind='contact_geometry'),
                  widen=(RunOffset(),), selection=CrossValidation())
#: the named recipes (``train --preset``)
RECIPES = {r.name: r for r in (DEFAULT, PAPER, GEOMETRY)}
