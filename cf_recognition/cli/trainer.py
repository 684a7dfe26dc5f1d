"""``cf-recognition train BAG... --out MODEL``: fit the EM-GMM CF classifier from recordings.

Reads the bags (``dataset.load_dataset``: wrench/pose paired by stamp, labels from the label
topic or a segmentation file, invalid/unpaired/unlabelled/``other`` samples dropped and
counted), builds the 12 features with a ``FeatureExtractor`` whose reference orientation is
the training data's mean orientation, fits one mixture per CF and writes the model with
``model_io.save_model`` (temporary file + rename: a failed run leaves no half-written model
and never replaces a good one). Prints a per-CF report and the time spent reading and fitting.

``--calibration BAG...`` sets the unknown-rejection thresholds from held-out normal recordings
instead of the training samples (``CFClassifier.calibrate_rejection`` at
``--rejection-quantile``): thresholds from the training run itself are optimistic for every
other run. The calibration bags are read with the same settings as the training bags.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import warnings
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

import numpy as np

from cf_recognition.cli.argtypes import nonnegative_float, nonnegative_int
from cf_recognition.cli.inputs import overlap_warnings, print_warnings
from cf_recognition.core.contact_geometry import ContactGeometryExtractor
from cf_recognition.core.mixture.gaussian import COVARIANCE_TYPES
from cf_recognition.core.pairing import DEFAULT_MAX_POSE_AGE_S, PAIR_EXACT, PAIRING_MODES
from cf_recognition.errors import CFRecognitionError, DatasetError
from cf_recognition.io.outputs import check_output_path
from cf_recognition.training.recipe import (
    BIC,
    DEFAULT,
    DEFAULT_CONTACT_POSE_SPREAD,
    DEFAULT_LOAD_RAMP,
    DEFAULT_REJECTION_QUANTILE,
    DEFAULT_WRENCH_BIAS_STD,
    FOLD_SCHEMES,
    GEOMETRY,
    GUIDED_POSE_OFFSET_STD_M,
    PAPER,
    ContactPoses,
    CrossValidation,
    Features,
    Fixed,
    LoadRamp,
    Recipe,
    RunOffset,
)
from cf_recognition.training.selection import SAMPLES_PER_PARAMETER

HELP = 'train the EM-GMM CF classifier from rosbag2 recordings (labels: topic or segmentation file)'

#: suffixes that make a --labels value a segmentation file rather than a topic name
SEGMENTATION_SUFFIXES = ('.csv', '.txt', '.yaml', '.yml')

__all__ = ['add_arguments', 'recipe_from_args', 'run']


def _components(value: str):
    if value == 'auto':
        return 'auto'
    try:
        n = int(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1 or 'auto', got {value!r}") \
            from err
    if n < 1:
        raise argparse.ArgumentTypeError(f'expected an integer >= 1, got {n}')
    return n


def wrench_bias_std(value: str) -> tuple[float, ...]:
    """``F,T`` (force N, torque N m, every axis), six values ``FX,FY,FZ,TX,TY,TZ``, or 0
    (an empty tuple: none; the option's absence, None, means the default)."""
    try:
        values = [float(v) for v in value.split(',')]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'expected F,T or six comma-separated numbers (N, N m) '
                                         f'or 0, got {value!r}') from err
    if len(values) not in (1, 2, 6) or (len(values) == 1 and values[0] != 0.0):
        raise argparse.ArgumentTypeError(f'expected F,T (two numbers), six numbers or 0, got '
                                         f'{value!r}')
    if not all(np.isfinite(v) and v >= 0.0 for v in values):
        raise argparse.ArgumentTypeError(f'expected finite numbers >= 0, got {value!r}')
    if not any(values):
        return ()
    if len(values) == 2:
        values = [values[0]] * 3 + [values[1]] * 3
    return tuple(values)


def _share(value: str) -> float:
    """--load-ramp: a float in [0, 1]."""
    share = nonnegative_float(value)
    if share > 1.0:
        raise argparse.ArgumentTypeError(f'expected a share in [0, 1], got {value!r}')
    return share


def _rejection_quantile(value: str):
    if value.lower() in ('none', 'off', '0'):
        return None
    try:
        q = float(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a quantile in (0, 0.5) or 'none', got "
                                         f'{value!r}') from err
    if not 0.0 < q < 0.5:
        raise argparse.ArgumentTypeError(f'expected a quantile in (0, 0.5), got {q}')
    return q


def add_label_arguments(parser: argparse.ArgumentParser) -> None:
    """The reading options shared by train and evaluate."""
    parser.add_argument('--labels', action='append', metavar='TOPIC|FILE',
                        help='label topic (std_msgs/String; default: /sim/contact_formation or '
                             'the only String topic) or a segmentation file per bag (CSV or YAML '
                             'rows "start, end, cf", seconds from the bag start; repeat the '
                             'option for several bags, in their order)')
    parser.add_argument('--wrench-topic', metavar='TOPIC',
                        help='WrenchStamped topic (default: /fri/wrench or the only one)')
    parser.add_argument('--pose-topic', metavar='TOPIC',
                        help='PoseStamped topic (default: /fri/pose or the only one)')
    parser.add_argument('--pair-tolerance-s', type=nonnegative_float, default=0.001, metavar='S',
                        help='largest wrench/pose stamp difference that still pairs '
                             '(default 0.001; 0: exact)')
    parser.add_argument('--pairing', choices=PAIRING_MODES, default=PAIR_EXACT,
                        help='how wrench and pose samples are put together: exact (one-to-one '
                             'by stamp within the tolerance: the FRI), nearest (each wrench '
                             'takes the closest pose within the tolerance) or hold (each wrench '
                             'takes the pose interpolated at its stamp: sensors of their own '
                             'rates and clocks); default exact')
    parser.add_argument('--max-pose-age-s', type=float, default=DEFAULT_MAX_POSE_AGE_S,
                        metavar='S', help='hold: a wrench whose last pose is older is stale, and '
                        f'no pose is interpolated across a longer gap (default '
                        f'{DEFAULT_MAX_POSE_AGE_S:g})')
    parser.add_argument('--vocabulary', metavar='CF,CF,...',
                        help='known CF names: a segmentation file naming another is an error')
    parser.add_argument('--fixture-pose', metavar='X,Y,Z,QX,QY,QZ,QW|FILE',
                        help='the stand\'s pose in the base frame for bags without a '
                             '/sim/fixture_pose topic (a bag\'s own topic wins): 7 numbers or '
                             'a YAML file {position: [x, y, z], orientation: [qx, qy, qz, qw]}; '
                             "evaluate also takes 'auto': register the stand online from the "
                             "samples, starting from the model's training stand")


def parse_fixture_pose(value: str | None):
    """``--fixture-pose`` -> FixturePose (None when not given); DatasetError names the problem."""
    if value is None:
        return None
    from cf_recognition.core.fixture import FixturePose
    from cf_recognition.errors import FeatureError

    path = Path(value)
    try:
        if path.suffix.lower() in ('.yaml', '.yml') or path.is_file():
            from cf_recognition.io import safe_yaml
            data = safe_yaml.load(path, '--fixture-pose file', DatasetError)
            if not isinstance(data, dict) or set(data) != {'position', 'orientation'}:
                raise DatasetError(f'--fixture-pose {value}: expected a mapping with position '
                                   '[x, y, z] and orientation [qx, qy, qz, qw]')
            values = list(data['position']) + list(data['orientation'])
        else:
            values = [float(v) for v in value.split(',')]
        return FixturePose.from_values(values, f'--fixture-pose {value}')
    except (ValueError, TypeError, FeatureError) as err:
        if isinstance(err, DatasetError):
            raise
        raise DatasetError(f'--fixture-pose {value}: {err}') from err


def pairing_kwargs(args: argparse.Namespace) -> dict:
    """The load_dataset keywords of the pairing options shared by train and evaluate."""
    return {'pair_tolerance_s': args.pair_tolerance_s, 'pairing': args.pairing,
            'max_pose_age_s': args.max_pose_age_s}


def vocabulary_of(args: argparse.Namespace) -> list[str] | None:
    """``--vocabulary`` as a list (None when not given)."""
    if not getattr(args, 'vocabulary', None):
        return None
    return [v.strip() for v in args.vocabulary.split(',') if v.strip()]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bags', nargs='+', metavar='BAG', help='rosbag2 recordings (mcap/sqlite3)')
    parser.add_argument('--out', required=True, type=Path, metavar='MODEL',
                        help='model file to write (.npz)')
    parser.add_argument('--preset', choices=('default', 'paper', 'geometry'), default=None,
                        help="the recipe (default: 'geometry' when the object is stated with "
                             "--object, --object-sides or --tool-to-object, else 'default'). "
                             "'default': the paper's wrench and pose features, selected per CF "
                             "and widened. 'paper': exactly the paper's model (3 full-covariance "
                             'components per CF, fixed, reg-covar 1e-6, no bias widening), no '
                             'selection; cannot be combined with --components, --selection, '
                             '--cv-score, --covariance, --reg-covar or --wrench-bias-std. '
                             "'geometry': the contact-geometry features (the object against the "
                             "stand's planes, the force along their normals: what the CF fixes "
                             'and another program of the same CFs does not change); needs the '
                             "stand's pose; the object defaults to the simulator's cube")
    parser.add_argument('--components', type=_components, default=None, metavar='N|auto',
                        help="Gaussian components per mixture, or 'auto' (default): per CF, "
                             'components (1-8), covariance type and regularisation chosen by '
                             '--selection')
    parser.add_argument('--selection', choices=('cv', 'bic'), default=None,
                        help="how 'auto' chooses: 'cv' (default) by cross-validation across "
                             'the demonstrations (leave one bag out; with one bag, one visit of '
                             'a CF or time blocks), components, covariance type and '
                             "regularisation; 'bic': components by BIC on the training "
                             'samples (the default with --structure per_signal)')
    parser.add_argument('--cv-score', choices=('csr', 'loglik'), default=None,
                        help="what the cross-validation maximises per CF: held-out CSR "
                             "(default) or held-out log-likelihood")
    parser.add_argument('--cv-folds', choices=FOLD_SCHEMES, default=None,
                        help="with several bags, the cross-validation's folds: 'recordings' "
                             "(leave one bag out), 'parts' (hold out the same part of every "
                             "bag's path) or 'both' (default: the two together)")
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object on stdout (cv_csr, cv_per_cf, folds, '
                             'selected, train_s, ...); the report goes to stderr')
    parser.add_argument('--structure', choices=('joint', 'per_signal'), default='joint',
                        help="one 12-D mixture per CF, or one 1-D mixture per signal per CF "
                             "(the paper's wording) (default joint)")
    parser.add_argument('--covariance', choices=COVARIANCE_TYPES, default=None,
                        help="covariance type of the joint mixtures (default: with 'cv' "
                             'chosen per CF among full and diag; otherwise full)')
    parser.add_argument('--priors', choices=('uniform', 'empirical'), default='uniform',
                        help='CF priors (default uniform)')
    default_bias = ','.join(f'{v:g}' for v in DEFAULT_WRENCH_BIAS_STD[2:4])
    parser.add_argument('--wrench-bias-std', type=wrench_bias_std, default=None,
                        metavar='F,T',
                        help='standard deviation of the wrench offset that differs from one run '
                             'to the next (force N, torque N m; or six values; 0: none); every '
                             "component's covariance is widened by it, as one demonstration "
                             f'cannot show it (default {default_bias}, the simulated '
                             "joint-torque FRI's, measured by cf-recognition fri-error)")
    parser.add_argument('--load-ramp', type=_share, default=None, metavar='SHARE',
                        help='copies of each contact CF\'s samples at a lower load, as a share '
                             'of its samples (0: none): every contact is made and broken '
                             'through all loads up to the one it holds, which a demonstration '
                             f'shows only where it enters from free space (default '
                             f'{DEFAULT_LOAD_RAMP:g}, the share of such ramps in simulated runs)')
    parser.add_argument('--contact-pose-spread', type=nonnegative_float, default=None,
                        metavar='C',
                        help="each contact CF's pose covariance is multiplied by 1 + C, however "
                             'many bags (0: none): a contact is held anywhere along its manifold '
                             '(a face slides on a plane), a demonstration shows only the part '
                             f'its program visits (default {DEFAULT_CONTACT_POSE_SPREAD:g})')
    parser.add_argument('--reg-covar', type=nonnegative_float, default=None, metavar='V',
                        help='variance added to every covariance diagonal, in standardised '
                             'units (default 1e-6)')
    parser.add_argument('--rejection-quantile', type=_rejection_quantile,
                        default=DEFAULT_REJECTION_QUANTILE, metavar='Q|none',
                        help='per-CF log-likelihood quantile stored for --reject-unknown in '
                             'evaluate and the node, of the training samples or, with '
                             f'--calibration, of the calibration samples (default '
                             f'{DEFAULT_REJECTION_QUANTILE})')
    parser.add_argument('--calibration', nargs='+', metavar='BAG', default=None,
                        help='held-out normal recordings (not the training bags, not a test '
                             'run) whose per-CF log-likelihood quantile sets the rejection '
                             'thresholds; CFs they lack keep their training thresholds')
    parser.add_argument('--calibration-labels', action='append', metavar='TOPIC|FILE',
                        help='like --labels, for the calibration bags (default: the label '
                             'topic of --labels; needed when --labels gives segmentation files)')
    parser.add_argument('--seed', type=nonnegative_int, default=0,
                        help='random seed of EM (default 0)')
    parser.add_argument('--object', type=Path, default=None, metavar='FILE',
                        help='the part the tool holds, a YAML file: sides_m (one length for a '
                             'cube, or three), tool_to_object [x, y, z, qx, qy, qz, qw] (optional, '
                             'default the tool frame at its centre); selects --preset geometry')
    parser.add_argument('--object-sides', type=_object_sides, default=None, metavar='S|X,Y,Z',
                        help='the sides of the box the tool holds, m (one for a cube); selects '
                             "--preset geometry (default there 0.07, the simulator's cube)")
    parser.add_argument('--tool-to-object', type=_tool_to_object, default=None,
                        metavar='X,Y,Z,QX,QY,QZ,QW',
                        help="the box's centre and axes in the tool frame; selects --preset "
                             'geometry (default there 0,0,0,0,0,0,1: the tool frame at its '
                             'centre)')
    parser.add_argument('--pose-offset-std', type=nonnegative_float, default=None, metavar='M',
                        help='the geometry recipe: standard deviation of the pose error at the '
                             "object's vertices that differs from one run to the next (m; "
                             'default 0: the distances are jittered by the pose resolution '
                             'only); each plane\'s distances are widened by it as one shift '
                             f"(the simulated robot's spread between hand-guided runs is "
                             f'{GUIDED_POSE_OFFSET_STD_M:g}, bench/pose_offset.py; '
                             'docs/training.md, "The run-to-run pose offset")')
    parser.add_argument('--pose-frame', choices=('auto', 'base', 'fixture'), default='auto',
                        help='pose features relative to the stand (fixture) or in the robot\'s '
                             'base frame (the paper); auto: fixture when the bags carry the '
                             "stand's pose or --fixture-pose gives it (default auto)")
    add_label_arguments(parser)


def resolve_labels(values: Sequence[str] | None, n_bags: int) -> dict:
    """``--labels`` values -> load_dataset keywords (label_topic or segmentation)."""
    if not values:
        return {}
    files = [v for v in values if Path(v).is_file() or Path(v).suffix.lower() in
             SEGMENTATION_SUFFIXES]
    if not files:
        if len(values) > 1:
            raise DatasetError(f'--labels given {len(values)} topics ({", ".join(values)}): one '
                               'label topic is read from every bag')
        return {'label_topic': values[0]}
    if len(files) != len(values):
        raise DatasetError(f'--labels mixes files and topics ({", ".join(values)}): give one '
                           'label topic, or one segmentation file per bag')
    missing = [f for f in files if not os.path.lexists(f)]
    if missing:
        raise DatasetError(f'segmentation file {missing[0]} does not exist')
    if len(files) != n_bags:
        raise DatasetError(f'{len(files)} segmentation file(s) for {n_bags} bag(s): give one '
                           '--labels FILE per bag, in the order of the bags')
    return {'segmentation': files}


#: train's report without a stated object (the default recipe, not chosen with --preset)
NO_GEOMETRY_WARNING = (
    'no object geometry stated: this model reads the wrench and the pose where the '
    'demonstrations held each contact and may not recognise another program of the same CFs '
    '(other tilts, places, forces); state the part with --object FILE (sides_m, '
    'tool_to_object) or --object-sides for the geometry recipe, or --preset default to keep '
    'this one')
#: options that choose or shape the model, refused with --preset paper
SELECTION_OPTIONS = {'components': '--components', 'selection': '--selection',
                     'cv_score': '--cv-score', 'cv_folds': '--cv-folds',
                     'covariance': '--covariance',
                     'reg_covar': '--reg-covar', 'wrench_bias_std': '--wrench-bias-std',
                     'load_ramp': '--load-ramp',
                     'contact_pose_spread': '--contact-pose-spread'}


def _selection_from_args(args: argparse.Namespace):
    """The recipe's selection from --components, --selection, --cv-score, --cv-folds,
    --covariance and --reg-covar."""
    components = 'auto' if args.components is None else args.components
    cv_options = args.cv_score or getattr(args, 'cv_folds', None)
    if components != 'auto':
        if args.selection or cv_options:
            raise CFRecognitionError(f'--selection/--cv-score choose among models; with '
                                     f'--components {components} there is nothing to choose: '
                                     "use --components auto")
        return Fixed(components, args.covariance or 'full')
    # cross-validation chooses joint mixtures; per-signal ones keep BIC by default
    method = args.selection or (
        'bic' if getattr(args, 'structure', 'joint') == 'per_signal' else 'cv')
    if method == 'bic':
        if cv_options:
            raise CFRecognitionError('--cv-score/--cv-folds are for --selection cv, not bic')
        return BIC(covariance_type=args.covariance or 'full')
    default = CrossValidation()
    return CrossValidation(
        criterion=args.cv_score or default.criterion,
        folds=getattr(args, 'cv_folds', None) or default.folds,
        covariance_types=(args.covariance,) if args.covariance else default.covariance_types,
        reg_covars=(args.reg_covar,) if args.reg_covar is not None else default.reg_covars)


def _object_sides(text: str) -> tuple[float, float, float]:
    try:
        values = [float(v) for v in text.split(',')]
    except ValueError:
        values = []
    if len(values) == 1:
        values *= 3
    if len(values) != 3 or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(f'expected one or three positive lengths (m), got '
                                         f'{text!r}')
    return (values[0], values[1], values[2])


def _tool_to_object(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        values = ()
    if len(values) != 7:
        raise argparse.ArgumentTypeError(f'expected X,Y,Z,QX,QY,QZ,QW (7 numbers), got {text!r}')
    return values


def read_object_file(path: Path) -> dict:
    """``--object FILE`` -> Features keywords (object_sides_m, tool_to_object); DatasetError
    names what is wrong."""
    from cf_recognition.io import safe_yaml
    data = safe_yaml.load(path, '--object file', DatasetError)
    if not isinstance(data, dict) or 'sides_m' not in data or \
            not set(data) <= {'sides_m', 'tool_to_object'}:
        raise DatasetError(f'--object {path}: expected a mapping with sides_m (one length or '
                           'three, m) and optionally tool_to_object [x, y, z, qx, qy, qz, qw]')
    sides, pose = data['sides_m'], data.get('tool_to_object', [0, 0, 0, 0, 0, 0, 1])
    try:
        out = {'object_sides_m': _object_sides(
            ','.join(str(v) for v in (sides if isinstance(sides, list) else [sides])))}
        if not isinstance(pose, list):
            raise argparse.ArgumentTypeError(f'expected a list of 7 numbers, got {pose!r}')
        out['tool_to_object'] = _tool_to_object(','.join(str(v) for v in pose))
    except argparse.ArgumentTypeError as err:
        raise DatasetError(f'--object {path}: {err}') from err
    return out


def stated_geometry(args: argparse.Namespace) -> dict:
    """The object the command line states (--object, then --object-sides and
    --tool-to-object in its place), as Features keywords; {} when none is stated."""
    geometry = read_object_file(args.object) if getattr(args, 'object', None) else {}
    for key, name in (('object_sides_m', 'object_sides'), ('tool_to_object', 'tool_to_object')):
        if getattr(args, name, None) is not None:
            geometry[key] = getattr(args, name)
    return geometry


def chosen_preset(args: argparse.Namespace) -> str:
    """--preset, or what it defaults to: 'geometry' when the object is stated, else
    'default'."""
    preset = getattr(args, 'preset', None)
    if preset is not None:
        return preset
    return 'geometry' if stated_geometry(args) else 'default'


def recipe_from_args(args: argparse.Namespace) -> Recipe:
    """The recipe the command line asks for: :data:`GEOMETRY` when the object is stated (or
    --preset geometry), else :data:`DEFAULT` (or :data:`PAPER` with --preset paper), with each
    given option in place of the recipe's own.

    Raises CFRecognitionError when --preset paper is combined with a selection option, or an
    object is stated with a preset that has no use for it.
    """
    preset = chosen_preset(args)
    geometry = stated_geometry(args)
    if geometry and preset != 'geometry':
        raise CFRecognitionError(f'--object/--object-sides/--tool-to-object describe the object '
                                 f'of the geometry recipe; --preset {preset} does not use it: '
                                 'drop them, or drop --preset')
    if getattr(args, 'pose_offset_std', None) is not None and preset != 'geometry':
        raise CFRecognitionError('--pose-offset-std widens the geometry recipe\'s distances: '
                                 'state the object (--object) or drop it')
    if preset == 'geometry':
        given = [flag for name, flag in (('load_ramp', '--load-ramp'),
                                         ('contact_pose_spread', '--contact-pose-spread'))
                 if getattr(args, name, None)]
        if given:
            raise CFRecognitionError(f'{", ".join(given)} shape the paper\'s wrench and pose '
                                     'features; the geometry recipe has no pose: drop them')
    features = (Features(kind='contact_geometry', **geometry) if preset == 'geometry' else
                Features(pose_frame=args.pose_frame))
    common = {'structure': args.structure, 'priors': args.priors, 'seed': args.seed,
              'rejection_quantile': args.rejection_quantile, 'features': features}
    if preset == 'paper':
        given = [flag for name, flag in SELECTION_OPTIONS.items()
                 if getattr(args, name, None) is not None]
        if given:
            raise CFRecognitionError(
                f'--preset paper fixes the model (3 full components per CF); it cannot be '
                f'combined with {", ".join(given)}: drop them, or drop --preset')
        return PAPER.replace(**common)
    base = GEOMETRY if preset == 'geometry' else DEFAULT
    recipe = base.replace(selection=_selection_from_args(args), **common)
    if args.reg_covar is not None:
        recipe = recipe.replace(reg_covar=args.reg_covar)
    for value, name, make in ((getattr(args, 'load_ramp', None), 'load_ramp', LoadRamp),
                              (getattr(args, 'contact_pose_spread', None), 'contact_poses',
                               ContactPoses)):
        if value is None:
            continue
        recipe = recipe.with_step(make(value)) if value else recipe.without(name)
    # the run offset: the wrench's (--wrench-bias-std) and the distances' (--pose-offset-std)
    offset = recipe.step('run_offset') or RunOffset((0.0,) * 6)
    bias, pose_offset = getattr(args, 'wrench_bias_std', None), getattr(args,
                                                                         'pose_offset_std', None)
    if bias is not None:
        offset = dataclasses.replace(offset, wrench_std=bias or (0.0,) * 6)
    if pose_offset is not None:
        offset = dataclasses.replace(offset, distance_std=pose_offset)
    recipe = (recipe.with_step(offset) if any(offset.wrench_std) or offset.distance_std else
              recipe.without('run_offset'))
    return recipe


def calibration_label_kwargs(args: argparse.Namespace) -> dict:
    """load_dataset label keywords for the calibration bags (same settings as training)."""
    if args.calibration_labels:
        return resolve_labels(args.calibration_labels, len(args.calibration))
    training = resolve_labels(args.labels, len(args.bags))
    if 'segmentation' in training:
        raise DatasetError('--labels gives segmentation files for the training bags: give '
                           'the calibration bags theirs with --calibration-labels FILE (one '
                           'per calibration bag, in their order)')
    return training


def check_calibration_cfs(calibration, trained_cfs, bags) -> None:
    """DatasetError naming the bag when a calibration bag has no sample of a trained CF."""
    trained = set(trained_cfs)
    labels = np.asarray(calibration.labels).astype(str)
    for index, bag in enumerate(bags):
        found = sorted(set(labels[calibration.source == index].tolist()))
        if not trained & set(found):
            raise DatasetError(
                f'calibration bag {bag} has no labelled sample of a trained CF (it holds '
                f'{found if found else "no labelled samples"}; trained: {sorted(trained)}): '
                'calibrate on a normal recording of the trained task, or check its labels')


def format_calibration(classifier) -> str:
    """Per CF: calibration samples, threshold and the unknown fraction the calibration data
    gets with it (and with the training threshold it replaces)."""
    record = classifier.rejection_calibration_
    lines = [f'rejection thresholds calibrated at quantile {record["quantile"]:g} on '
             f'{len(record["sources"])} bag(s) ({record["n_ignored"]} samples of other labels '
             'ignored):',
             f'{"CF":<10} {"samples":>8} {"threshold":>12} {"unknown %":>10} '
             f'{"with training threshold %":>25}']
    for cf, threshold in zip(classifier.labels_, classifier.rejection_thresholds_):
        if cf in record['kept_training']:
            lines.append(f'{cf:<10} {0:>8d} {threshold:>12.3f} {"-":>10} {"-":>25}  '
                         '(no calibration samples: training threshold kept)')
            continue
        before = record['unknown_fraction_before'][cf]
        lines.append(f'{cf:<10} {record["n_samples"][cf]:>8d} {threshold:>12.3f} '
                     f'{100 * record["unknown_fraction"][cf]:>10.2f} '
                     f'{"-" if before is None else f"{100 * before:.2f}":>25}')
    sparse = [cf for cf, n in record['n_samples'].items() if n * record['quantile'] < 1.0]
    if sparse:
        lines.append(f'note: {", ".join(sparse)} have fewer than 1/q = '
                     f'{1.0 / record["quantile"]:.0f} calibration samples: their threshold is '
                     'about their lowest calibration log-likelihood; more calibration '
                     'recordings make it steadier')
    return '\n'.join(lines)


def format_fit_report(fit_report: list[dict]) -> str:
    """The per-CF training table (per_signal components: 12x3 = 3 for each of 12 signals,
    1..5 = from 1 to 5 depending on the signal)."""
    lines = [f'{"CF":<10} {"samples":>8} {"components":>10} {"converged":>9} '
             f'{"iterations":>10} {"mean log-lik":>12} {"fit s":>7}']
    for r in fit_report:
        comps = r['n_components']
        if not isinstance(comps, int):  # per_signal: one count per signal
            comps = f'{len(comps)}x{comps[0]}' if len(set(comps)) == 1 else \
                f'{min(comps)}..{max(comps)}'
        lines.append(f'{r["label"]:<10} {r["n_samples"]:>8d} {comps:>10} '
                     f'{"yes" if r["converged"] else "NO":>9} {r["n_iter"]:>10d} '
                     f'{r["mean_log_likelihood"]:>12.3f} {r["fit_s"]:>7.3f}')
    return '\n'.join(lines)


#: what the CSR of a fold plan's folds estimates (train's report)
FOLD_MEANING = {'recordings': 'leaving one bag out (a repeat of a demonstration)',
                'parts': 'holding out the same part of every bag (poses no bag shows)'}


def format_cv_report(cv: dict, fit_report: list[dict]) -> str:
    """The cross-validation: its CSR overall, per fold and per CF, and what it chose."""
    folds = ', '.join(f'fold {f["fold"]} {100 * f["csr"]:.2f} % ({f["held_out"]})'
                      for f in cv['folds'])
    lines = [f'cross-validated CSR {100 * cv["cv_csr"]:.2f} % (held-out samples per fold: '
             f'{folds}); chosen by held-out {cv["criterion"]}' if cv['cv_csr'] is not None
             else 'cross-validation: no CF could be held out']
    by = cv.get('cv_csr_by_folds') or {}
    if by:
        lines.append('  of which ' + '; '.join(
            f'{FOLD_MEANING.get(name, name)} {100 * value:.2f} %' for name, value in by.items()))
    nxt = cv.get('next_run')
    if nxt:
        lines.append(f'expected CSR on a repeat of the demonstrations: {100 * nxt["csr"]:.2f} % '
                     f'({nxt["method"]})')
    lines.append(f'{"CF":<10} {"cv CSR %":>8} {"components":>10} {"covariance":>10} '
                 f'{"reg_covar":>9} {"prior":>6}  folds')
    for r in fit_report:
        cf = r['label']
        sel = cv['selected'][cf]
        rate = cv['cv_per_cf'].get(cf)
        lines.append(f'{cf:<10} {"-" if rate is None else f"{100 * rate:.2f}":>8} '
                     f'{sel["n_components"]:>10d} {sel["covariance_type"]:>10} '
                     f'{sel["reg_covar"]:>9.0e} {sel["prior_strength"]:>6.2g}  '
                     f'{cv["scheme"].get(cf, "")}')
    caps = cv.get('caps') or {}
    if caps:
        spp = cv.get('samples_per_parameter', SAMPLES_PER_PARAMETER)
        lines.append(f'components capped by the samples ({spp:g} per parameter): ' + '; '.join(
            f'{cf} ' + ' '.join(f'{t}<={k}' for t, k in c.items()) for cf, c in caps.items()))
    if cv['notes']:
        lines.append('not validated (fallbacks):')
        lines += [f'  - {note}' for note in cv['notes']]
    return '\n'.join(lines)


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    from cf_recognition.core.model_io import is_model_file, save_model
    from cf_recognition.io.dataset import load_dataset, summarise_report
    from cf_recognition.io.progress import StderrProgress
    from cf_recognition.training.train import train

    as_json = bool(getattr(args, 'json', False))
    stdout = out if out is not None else sys.stdout
    out = sys.stderr if as_json else stdout  # --json: the object alone on stdout
    recipe = recipe_from_args(args)
    model_path = Path(args.out)
    if model_path.is_dir():
        raise CFRecognitionError(f'--out {model_path} is a directory: name a model file')
    inputs = [*args.bags, *(args.calibration or []), *(args.labels or []),
              *(args.calibration_labels or [])]
    check_output_path(model_path, [p for p in inputs if Path(p).exists()])
    if os.path.lexists(model_path) and not is_model_file(model_path):
        raise CFRecognitionError(f'--out {model_path} exists and is not a model file: choose '
                                 'another name, or move it away first')
    overlaps = overlap_warnings([('training', args.bags),
                                 ('calibration', args.calibration or [])],
                                [('training', 'calibration')])
    print_warnings(overlaps)
    label_kwargs = resolve_labels(args.labels, len(args.bags))
    vocabulary = vocabulary_of(args)

    t0 = time.perf_counter()
    fixture = parse_fixture_pose(args.fixture_pose)
    dataset = load_dataset(args.bags, wrench_topic=args.wrench_topic, pose_topic=args.pose_topic,
                           progress=StderrProgress(), vocabulary=vocabulary, fixture=fixture,
                           **pairing_kwargs(args), **label_kwargs)
    read_s = time.perf_counter() - t0
    report = dataset.report
    print(f'read {len(args.bags)} bag(s) in {read_s:.2f} s: {summarise_report(report)}', file=out)
    if report['invalid'] or report['unpaired']:
        print(f'skipped {report["invalid"]} invalid and {report["unpaired"]} unpaired '
              'messages (see the counts above)', file=sys.stderr)

    calibration = None
    if args.calibration:
        if args.rejection_quantile is None:
            raise CFRecognitionError('--calibration needs a --rejection-quantile (e.g. 0.001), '
                                     "not 'none'")
        t_cal = time.perf_counter()
        calibration = load_dataset(args.calibration, wrench_topic=args.wrench_topic,
                                   pose_topic=args.pose_topic, **pairing_kwargs(args),
                                   progress=StderrProgress(), vocabulary=vocabulary,
                                   fixture=fixture, **calibration_label_kwargs(args))
        check_calibration_cfs(calibration, dataset.report['per_label'], args.calibration)
        print(f'read {len(args.calibration)} calibration bag(s) in '
              f'{time.perf_counter() - t_cal:.2f} s: {summarise_report(calibration.report)}',
              file=out)

    # how the bags were read (how the model was fitted is the recipe, stored beside it)
    settings = {'pair_tolerance_s': args.pair_tolerance_s, 'pairing': args.pairing,
                'max_pose_age_s': args.max_pose_age_s,
                'labels': args.labels or 'label topic (default)',
                'wrench_topic': args.wrench_topic, 'pose_topic': args.pose_topic,
                'calibration': ([str(Path(b).resolve()) for b in args.calibration]
                                if args.calibration else None),
                'calibration_labels': args.calibration_labels,
                'fixture_pose': args.fixture_pose}
    metadata = {
        'created_utc': datetime.now(UTC).isoformat(timespec='seconds'),
        'trainer': 'cf-recognition train',
        'sources': [str(Path(b).resolve()) for b in args.bags],
        'settings': settings,
        'dataset': report,
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        model, timing = train(dataset, recipe, metadata)
    warning_texts = [str(w.message) for w in caught]
    warning_texts += getattr(model.classifier, 'support_warnings_', [])
    if getattr(args, 'preset', None) is None and recipe.name == 'default':
        warning_texts.append(NO_GEOMETRY_WARNING)
    for text in warning_texts:
        print(f'warning: {text}', file=sys.stderr)
    if calibration is not None:
        X_cal = calibration.features(model.extractor)
        model.classifier.calibrate_rejection(X_cal, calibration.labels, args.rejection_quantile,
                                             sources=settings['calibration'])
        model.metadata['calibration_dataset'] = calibration.report
    fit_s = timing['features_s'] + timing['fit_s']
    model.metadata['timing_s'] = {'read_s': read_s, **timing, 'total_s': read_s + fit_s}
    replaced = model_path.exists()
    save_model(model, model_path)

    clf = model.classifier
    print(format_fit_report(clf.fit_report_), file=out)
    cv = getattr(clf, 'cv_report_', None)
    if cv is not None:
        print(format_cv_report(cv, clf.fit_report_), file=out)
    else:
        print('no cross-validation (fixed model): the CSR of the next run is not estimated; '
              "--components auto (the default) validates", file=out)
    for text in warning_texts:  # the report repeats them
        print(f'warning: {text}', file=out)
    if calibration is not None:
        print(format_calibration(clf), file=out)
    print(f'training time: read {read_s:.3f} s + fit {fit_s:.3f} s (features '
          f'{timing["features_s"]:.3f} s) = {read_s + fit_s:.3f} s for {len(dataset)} samples',
          file=out)
    offset, ramp, poses = (recipe.step(name) for name in ('run_offset', 'load_ramp',
                                                          'contact_poses'))
    bias = None if offset is None or not any(offset.wrench_std) else offset.wrench_std
    if offset is not None and offset.distance_std:
        print(f'distances widened for the run-to-run pose offset: std '
              f'{1000 * offset.distance_std:g} mm (--pose-offset-std; 0: none)', file=out)
    if bias is not None:
        print('wrench widened for the run-to-run offset: std F ' +
              ' '.join(f'{v:g}' for v in bias[:3]) + ' N, T ' +
              ' '.join(f'{v:g}' for v in bias[3:6]) + ' N m (--wrench-bias-std; 0: none)',
              file=out)
    else:
        print('no run-to-run wrench offset modelled (--wrench-bias-std 0 or --preset paper)',
              file=out)
    from cf_recognition.training.estimates import measured_load_ramp_share
    ramps = measured_load_ramp_share(dataset.wrench[:, :3], dataset.labels, dataset.source)
    seen = ('no contact in these bags starts or ends in free space' if ramps is None else
            f'in these bags {100 * ramps:.1f} % of the samples of contacts next to free space '
            'lie below 0.9 of their held load')
    if ramp is not None and ramp.share:
        print(f'contact CFs fitted with {ramp.share:g} times their samples as load-ramp '
              f'copies (--load-ramp; 0: none); {seen}', file=out)
    else:
        print(f'no load-ramp copies (--load-ramp 0, --preset paper or the geometry recipe); '
              f'{seen}', file=out)
    if poses is not None and poses.spread:
        print(f'contact CFs (all but {clf.free_space_label_}) widened in pose: covariance '
              f'times 1 + {poses.spread:g} (--contact-pose-spread; 0: none)',
              file=out)
    else:
        print('contact poses not widened (--contact-pose-spread 0, --preset paper or the '
              'geometry recipe)', file=out)
    next_program = model.metadata.get('next_program_csr')
    if next_program is not None:
        lo, hi = model.metadata['next_program_force_scale']
        print(f'expected on another program of the same CFs: CSR {100 * next_program:.2f} % '
              f'(the training samples with every contact visit pressed x{lo:g}-{hi:g} and a '
              'fresh run offset; the tilts and places of another program the features do not '
              'see)', file=out)
    elif NO_GEOMETRY_WARNING not in warning_texts:
        print('another program of the same CFs (other tilts, places, forces) is not '
              "estimated: the paper's features see where the demonstration held each contact "
              '(--object FILE states the part for the geometry recipe, which reads the contact '
              'itself)', file=out)
    frame = model.extractor.pose_frame
    if frame == 'fixture':
        where = model.extractor.training_fixture
        what = ('contact-geometry features' if isinstance(model.extractor,
                                                           ContactGeometryExtractor)
                else 'pose features')
        print(f'{what} in the fixture frame' + (
            f' (trained on the stand at {", ".join(f"{v:.4f}" for v in where.values)})'
            if where else ' (trained on several stand poses)'), file=out)
    print(f'model {model.model_id} written to {model_path}'
          f'{" (replaced the previous file)" if replaced else ""}', file=out)
    print_warnings(overlaps, out)
    if as_json:
        next_run = (cv or {}).get('next_run') or {}
        selected = (cv['selected'] if cv is not None else
                    {r['label']: {'n_components': r['n_components'],
                                  'covariance_type': clf.covariance_types_[r['label']],
                                  'reg_covar': recipe.reg_covar, 'prior_strength': 0.0}
                     for r in clf.fit_report_})
        result = {
            'model': str(model_path), 'model_id': model.model_id,
            'preset': getattr(args, 'preset', None), 'recipe': recipe.name,
            'pose_offset_std': None if offset is None else offset.distance_std,
            'n_samples': len(dataset),
            'wrench_bias_std': None if bias is None else list(bias),
            'load_ramp': 0.0 if ramp is None else ramp.share,
            'load_ramp_measured': ramps,
            'contact_pose_spread': 0.0 if poses is None else poses.spread,
            'cv_csr': None if cv is None else cv['cv_csr'],
            'cv_csr_by_folds': None if cv is None else cv.get('cv_csr_by_folds') or None,
            'next_run_csr': next_run.get('csr'),
            'next_run_method': next_run.get('method'),
            'next_program_csr': model.metadata.get('next_program_csr'),
            'cv_per_cf': None if cv is None else cv['cv_per_cf'],
            'folds': None if cv is None else cv['folds'],
            'cv_criterion': None if cv is None else cv['criterion'],
            'cv_scheme': None if cv is None else cv['scheme'],
            'selected': selected,
            'caps': None if cv is None else cv['caps'],
            'notes': [] if cv is None else cv['notes'],
            'warnings': warning_texts + overlaps,
            'per_cf': [{k: r[k] for k in ('label', 'n_samples', 'n_components', 'converged',
                                          'n_iter', 'mean_log_likelihood')}
                       for r in clf.fit_report_],
            'read_s': read_s, 'fit_s': fit_s, 'train_s': read_s + fit_s,
        }
        print(json.dumps(result, allow_nan=False), file=stdout)
    return 0
