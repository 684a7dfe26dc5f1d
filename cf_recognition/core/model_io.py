"""Model files: a trained CF classifier + feature extractor as plain arrays, never pickle.

Format (``.npz`` = a zip of ``.npy`` arrays, read with ``allow_pickle=False``):

==============================  ===============================================================
key                             content
==============================  ===============================================================
``metadata_json``               0-d unicode array: JSON with ``format`` ('cf_recognition.model'),
                                ``format_version``, ``labels``, ``feature_names``,
                                ``structure``, ``covariance_types`` and ``n_components``
                                (per CF), ``free_space`` (the CF of free space),
                                ``fit_report``, the caller's ``metadata`` (from ``train``:
                                the ``recipe`` it was trained with, ``sample_rate_hz``,
                                ``dwell_time_s``, sources, ...), ``cv`` (the cross-validated
                                selection's record, when it chose the mixtures) and, when
                                the rejection thresholds
                                were calibrated on held-out data, ``rejection_calibration``
                                (``CFClassifier.calibrate_rejection``'s record); with
                                rejection thresholds from training, ``switch_hold`` (the
                                samples rejection holds unknown after each change of the
                                winner: ``samples``, ``coverage``, ...);
                                ``pose_frame`` ('base' or 'fixture'; absent = 'base') and,
                                for a fixture-relative model, ``training_fixture_pose``
                                (x, y, z, qx, qy, qz, qw of the stand it was trained on)
``labels``                      (C,) unicode, CF labels in column order
``feature_names``               (d,) unicode
``feature_mean``                (d,) standardisation shift
``feature_scale``               (d,) standardisation scale (> 0)
``log_priors``                  (C,)
``reference_quaternion_xyzw``   (4,) the feature extractor's reference orientation
``gmm_{i}_{j}_weights``         (k,) mixture of CF i (j = 0 for 'joint'; j = signal index for
``gmm_{i}_{j}_means``           (k, d') 'per_signal', d' = 1)
``gmm_{i}_{j}_covariances``     covariances: (k, d', d') 'full', (d', d') 'tied', (k, d')
                                'diag', (k,) 'spherical' (``covariance_type``)
``rejection_log_likelihood``    optional (C,) unknown-rejection thresholds
``content_sha256``              0-d unicode: sha256 over every other array, keys sorted, each
                                as key, dtype, shape and raw bytes (see :func:`content_sha256`)
==============================  ===============================================================

Optional arrays are added under new keys; a reader ignores keys it does not know (they are
still covered by the hash), so adding one is not a format break. ``format_version`` changes
only when an existing key changes meaning or goes.

Version 1 (before the training layer) held ``training``, the classifier's constructor
arguments, and one ``covariance_type`` for files without ``covariance_types``, and no
``free_space``: such files still load (their free space is the CF whose mixture has the
weakest mean force, as version 1's readers took it); version 2 stores what was fitted only.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import zipfile
from pathlib import Path
from typing import cast

import numpy as np

from cf_recognition.core.bounded import loads_json, regular_file_size
from cf_recognition.core.classifier import CFClassifier
from cf_recognition.core.contact_geometry import (
    ContactGeometryExtractor,
    ContactGeometryFeatures,
)
from cf_recognition.core.decision import MAX_HOLD_SAMPLES
from cf_recognition.core.features import FEATURE_BLOCKS, FEATURE_NAMES, FeatureExtractor
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.mixture.gaussian import COVARIANCE_TYPES, GaussianMixture, covariance_shape
from cf_recognition.core.schema import Field, Mapping, check, label_field
from cf_recognition.errors import CFRecognitionError, ModelFileError

__all__ = ['CFModel', 'FORMAT', 'FORMAT_VERSION', 'content_sha256', 'is_model_file',
           'load_model', 'model_to_arrays', 'save_model', 'write_arrays']

FORMAT = 'cf_recognition.model'
FORMAT_VERSION = 2
#: the versions this reader loads
READ_VERSIONS = (1, 2)
HASH_KEY = 'content_sha256'
_REQUIRED = ('metadata_json', 'labels', 'feature_names', 'feature_mean', 'feature_scale',
             'log_priors', 'reference_quaternion_xyzw', HASH_KEY)
_MAX_MEMBERS = 100000
#: bounds of a model file (see _member_limits): far above anything train writes (7 CFs x 12
#: features x at most 8 components with 'auto'), far below what would exhaust memory
MAX_LABELS = 1000
MAX_FEATURES = 64
MAX_COMPONENTS = 256
MAX_NAME_CHARS = 200
MAX_METADATA_CHARS = 4_000_000
MAX_FILE_BYTES = 256 * 1024 * 1024
_NPY_HEADER_SLACK = 65536


def content_sha256(arrays: dict) -> str:
    """sha256 hex digest over all arrays except ``content_sha256``, in sorted key order.

    Each array contributes its key, dtype string, shape and C-order bytes, so the digest is
    independent of zip layout and compression.
    """
    h = hashlib.sha256()
    for key in sorted(arrays):
        if key == HASH_KEY:
            continue
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode('utf-8'))
        h.update(b'\0' + a.dtype.str.encode('ascii') + b'\0' + repr(a.shape).encode('ascii'))
        h.update(a.tobytes())
    return h.hexdigest()


@dataclasses.dataclass
class CFModel:
    """What a model file holds: the classifier, the feature extractor and free metadata.

    ``metadata`` must be JSON-serialisable (e.g. training bags, date, trainer version).
    """

    classifier: CFClassifier
    extractor: FeatureExtractor | ContactGeometryExtractor
    metadata: dict = dataclasses.field(default_factory=dict)
    #: the content hash stored in the file this model was loaded from (None if not loaded):
    #: the model's id is the file's, also when this version would serialise it differently
    file_hash: str | None = dataclasses.field(default=None, compare=False)

    @property
    def labels(self) -> tuple[str, ...]:
        """CF labels, in the column order of every per-CF output."""
        return self.classifier.labels_

    @property
    def content_hash(self) -> str:
        """Full sha256 of the model's arrays (what a saved file carries; the loaded file's)."""
        return self.file_hash or content_sha256(model_to_arrays(self))

    @property
    def model_id(self) -> str:
        """Short id: the first 12 hex digits of the content hash."""
        return self.content_hash[:12]


def _unicode(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=np.str_)


def _json_ready(value):
    """numpy scalars/arrays inside metadata -> plain Python."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def model_to_arrays(model: CFModel) -> dict:
    """The arrays of a model file (including ``content_sha256``), keyed as in the module doc."""
    clf = model.classifier
    if not hasattr(clf, 'mixtures_'):
        raise ModelFileError('the classifier is not fitted: fit it before saving a model')
    joint = clf.structure == 'joint'
    meta = {
        'format': FORMAT,
        'format_version': FORMAT_VERSION,
        'labels': list(clf.labels_),
        'feature_names': list(model.extractor.feature_names),
        'structure': clf.structure,
        'covariance_types': dict(clf.covariance_types_),
        'n_components': {cf: clf.n_components_[cf] for cf in clf.labels_},
        'free_space': clf.free_space_label_,
        'rejection_quantile': clf.rejection_quantile_,
        'fit_report': clf.fit_report_,
        'metadata': model.metadata,
        'pose_frame': model.extractor.pose_frame,
    }
    if model.extractor.training_fixture is not None:
        meta['training_fixture_pose'] = model.extractor.training_fixture.values
    if isinstance(model.extractor, ContactGeometryExtractor):
        meta['contact_geometry'] = model.extractor.features.to_dict()
    if clf.rejection_calibration_ is not None:
        meta['rejection_calibration'] = clf.rejection_calibration_
    if clf.switch_hold_ is not None:
        meta['switch_hold'] = clf.switch_hold_
    if clf.cv_report_ is not None:
        meta['cv'] = clf.cv_report_
    try:
        meta_text = json.dumps(_json_ready(meta), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ModelFileError(f'model metadata is not JSON-serialisable: {err}') from err
    arrays = {
        'metadata_json': np.array(meta_text, dtype=np.str_),
        'labels': _unicode(clf.labels_),
        'feature_names': _unicode(model.extractor.feature_names),
        'feature_mean': np.asarray(clf.feature_mean_, dtype=np.float64),
        'feature_scale': np.asarray(clf.feature_scale_, dtype=np.float64),
        'log_priors': np.asarray(clf.log_priors_, dtype=np.float64),
        'reference_quaternion_xyzw': np.asarray(model.extractor.reference_quaternion_xyzw,
                                                dtype=np.float64),
    }
    for i, mix in enumerate(clf.mixtures_):
        row: list = [mix] if joint else mix
        for j, m in enumerate(row):
            arrays[f'gmm_{i}_{j}_weights'] = np.asarray(m.weights_, dtype=np.float64)
            arrays[f'gmm_{i}_{j}_means'] = np.asarray(m.means_, dtype=np.float64)
            arrays[f'gmm_{i}_{j}_covariances'] = np.asarray(m.covariances_, dtype=np.float64)
    if clf.rejection_thresholds_ is not None:
        arrays['rejection_log_likelihood'] = np.asarray(clf.rejection_thresholds_,
                                                        dtype=np.float64)
    arrays[HASH_KEY] = np.array(content_sha256(arrays), dtype=np.str_)
    return arrays


def current_umask() -> int:
    """The process's umask, read without changing it (Linux: /proc/self/status)."""
    try:
        with open('/proc/self/status') as fh:
            for line in fh:
                if line.startswith('Umask:'):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore (not atomic, but brief)
    os.umask(mask)
    return mask


def write_arrays(arrays: dict, path) -> Path:
    """Write arrays as an .npz atomically (temp file in the same directory, then rename)."""
    path = Path(path)
    for key, a in arrays.items():
        if np.asarray(a).dtype.hasobject:
            raise ModelFileError(f'array {key!r} has dtype object: model files hold plain arrays')
    directory = path.parent if str(path.parent) else Path('.')
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=path.name + '.', suffix='.partial',
                                        dir=directory)
    except OSError as err:
        raise ModelFileError(f'cannot write model file {path}: {err}') from err
    try:
        with os.fdopen(fd, 'wb') as fh:
            np.savez(fh, **arrays)
            fh.flush()
            # mkstemp makes the file 0600; a model must be readable as any file the user
            # creates (e.g. by a robot's service account in the user's group).
            os.fchmod(fh.fileno(), 0o666 & ~current_umask())
            os.fsync(fh.fileno())
        os.replace(tmp_name, path)
    except OSError as err:
        raise ModelFileError(f'cannot write model file {path}: {err}') from err
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return path


def is_model_file(path) -> bool:
    """Whether ``path`` is a regular file that looks like a model file (a zip holding
    ``metadata_json.npy``): what an ``--out`` may replace."""
    try:
        if not os.path.isfile(path):
            return False
        with zipfile.ZipFile(path) as zf:
            return 'metadata_json.npy' in zf.namelist()
    except (OSError, zipfile.BadZipFile, zipfile.LargeZipFile):
        return False


def save_model(model: CFModel, path) -> Path:
    """Save a model as ``.npz`` (atomic). Returns the path. Raises ModelFileError."""
    return write_arrays(model_to_arrays(model), path)


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------

#: what ``train`` writes into a model's free ``metadata`` that the pipeline reads later: checked
#: at load, so that no later parameter change meets a bad value
TRAINING_METADATA_SCHEMA = Mapping({
    'dwell_time_s': Field('number', above=0.0, high=1e6, nullable=True),
    'sample_rate_hz': Field('number', above=0.0, high=1e9, nullable=True),
    'recipe': Field('mapping', nullable=True),
}, open=True)

#: the metadata JSON of a model file (open: keys a later version adds are kept, unread)
METADATA_SCHEMA = Mapping({
    'format': Field('str'),
    'format_version': Field('int'),
    'labels': Field('list', min_len=1, max_len=MAX_LABELS, items=label_field()),
    'feature_names': Field('list', min_len=1, max_len=MAX_FEATURES,
                           items=Field('str', max_chars=MAX_NAME_CHARS)),
    'structure': Field('str', choices=('joint', 'per_signal')),
    'covariance_type': Field('str'),   # one of COVARIANCE_TYPES: checked below
    'n_components': Field('mapping', nullable=True),
    'training': Field('mapping'),                 # version 1 only, not read
    'free_space': label_field(nullable=True),
    'rejection_quantile': Field('number', above=0.0, high=0.5, nullable=True),
    'fit_report': Field('list', nullable=True, items=Field('mapping')),
    'metadata': Field('mapping', nullable=True, keys=TRAINING_METADATA_SCHEMA),
    'rejection_calibration': Field('mapping', nullable=True),
    # the switch hold of rejection (core.decision.switch_hold_samples's record)
    'switch_hold': Field('mapping', nullable=True, keys=Mapping({
        'samples': Field('int', low=0, high=MAX_HOLD_SAMPLES),
        'coverage': Field('number', above=0.0, high=1.0, nullable=True),
        'n_switches': Field('int', low=0, nullable=True),
        'n_disagreeing': Field('int', low=0, nullable=True),
    }, required=('samples',), open=True)),
    'pose_frame': Field('str'),
    'training_fixture_pose': Field('any'),   # FixturePose.from_values checks it
    # the contact-geometry features (ContactGeometryFeatures.from_dict checks it)
    'contact_geometry': Field('mapping', nullable=True),
}, required=('format', 'format_version', 'labels', 'feature_names', 'structure'),
    open=True)


def _member_limits(headers: dict, path: Path) -> tuple[dict, int]:
    """Per-member byte limits and the total limit of a model file, from the label and feature
    counts its ``labels`` and ``feature_names`` headers declare (read before any data).

    The largest legal array is a mixture's (k, d, d) covariances with k <= MAX_COMPONENTS; the
    total is every CF's mixtures at that size, the texts at their caps, and 1 MiB for the small
    arrays and keys a later version may add.
    """
    counts = {}
    for key, cap in (('labels', MAX_LABELS), ('feature_names', MAX_FEATURES)):
        if key not in headers:
            raise ModelFileError(f'{path}: missing array {key!r}: not a complete cf_recognition '
                                 'model file; retrain')
        shape = headers[key][0]
        if len(shape) != 1 or not 1 <= shape[0] <= cap:
            raise ModelFileError(f'{path}: {key!r} has shape {shape}, expected (n,) with '
                                 f'1 <= n <= {cap}: not a model file')
        counts[key] = shape[0]
    n_cf, d = counts['labels'], counts['feature_names']
    text = 4 * MAX_NAME_CHARS   # numpy stores unicode as UCS-4
    numeric = 8 * max(MAX_COMPONENTS * d * d, MAX_COMPONENTS * d, n_cf, 4)
    limits = {'labels': n_cf * text, 'feature_names': d * text,
              'metadata_json': 4 * MAX_METADATA_CHARS, HASH_KEY: 4 * 64}
    mixtures = 8 * n_cf * MAX_COMPONENTS * max(1 + d + d * d, 3 * d)
    total = limits['labels'] + limits['feature_names'] + limits['metadata_json'] + mixtures \
        + (1 << 20)
    return {key: limits.get(key, numeric) for key in headers}, total


def _read_arrays(path: Path) -> dict:
    """Every array of an .npz, bounded before any data is read.

    The file must be a regular file (a named pipe would block, ``/dev/zero`` never ends);
    each member's ``.npy`` header is read first: object dtypes (pickle) are refused, and its
    declared size and the zip's declared uncompressed size must lie within the limits
    :func:`_member_limits` derives from the label and feature counts; the zip's sizes bound
    what decompression may produce, so a zip bomb stops at its declared size.
    """
    if not os.path.lexists(path):
        raise ModelFileError(f'no model file at {path}: train one with `cf-recognition train`')
    regular_file_size(path, 'model file', ModelFileError, MAX_FILE_BYTES)
    try:
        with zipfile.ZipFile(path) as zf:
            members = zf.infolist()
            if len(members) > _MAX_MEMBERS:
                raise ModelFileError(f'{path} holds {len(members)} arrays: not a model file')
            headers = {}
            for info in members:
                if not info.filename.endswith('.npy'):
                    raise ModelFileError(f'{path}: member {info.filename!r} is not an .npy '
                                         'array: not a model file')
                key = info.filename[:-4]
                if info.flag_bits & 0x1:   # zipfile would raise RuntimeError (no password)
                    raise ModelFileError(f'{path}: member {info.filename!r} is encrypted: not '
                                         'a model file')
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise ModelFileError(f'{path}: array {key!r} has unsupported .npy '
                                             f'version {version}')
                    if dtype.hasobject:
                        raise ModelFileError(
                            f'{path}: array {key!r} has dtype object (pickled Python objects); '
                            'refused without unpickling: model files hold plain arrays only')
                headers[key] = (shape, dtype, info)
            limits, total_limit = _member_limits(headers, path)
            total = 0
            for key, (shape, dtype, info) in headers.items():
                declared = math.prod(shape) * dtype.itemsize
                if declared > limits[key] or info.file_size > limits[key] + _NPY_HEADER_SLACK:
                    raise ModelFileError(
                        f'{path}: array {key!r} declares {max(declared, info.file_size)} bytes '
                        f'(shape {shape}), more than the {limits[key]} a model of '
                        f'{headers["labels"][0][0]} CFs and {headers["feature_names"][0][0]} '
                        'features needs: not a model file (or a hostile one)')
                total += info.file_size
            if total > total_limit:
                raise ModelFileError(f'{path}: {total} bytes uncompressed, more than the '
                                     f'{total_limit} a model of this size needs: not a model '
                                     'file')
            arrays = {}
            for key, (_, _, info) in headers.items():
                with zf.open(info) as fh:
                    arrays[key] = np.lib.format.read_array(fh, allow_pickle=False)
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError) as err:
        raise ModelFileError(f'{path} is truncated or corrupt ({err}): re-copy or retrain '
                             'the model') from err
    except (ValueError, OSError, NotImplementedError) as err:
        # NotImplementedError: a zip compression method Python does not implement
        raise ModelFileError(f'{path} cannot be read as a model file ({err}): re-copy or '
                             'retrain the model') from err
    return arrays


def _text(arrays: dict, key: str, path: Path) -> str:
    a = arrays[key]
    if a.shape != () or a.dtype.kind != 'U':
        raise ModelFileError(f'{path}: {key!r} must be a 0-d unicode array, got '
                             f'dtype {a.dtype} shape {a.shape}')
    return str(a[()])


def _float_array(arrays: dict, key: str, shape: tuple, path: Path) -> np.ndarray:
    if key not in arrays:
        raise ModelFileError(f'{path}: missing array {key!r}: the file is incomplete; retrain')
    a = arrays[key]
    if a.dtype.kind != 'f':
        raise ModelFileError(f'{path}: {key!r} must hold floats, got dtype {a.dtype}')
    if a.shape != shape:
        raise ModelFileError(f'{path}: {key!r} has shape {a.shape}, expected {shape}')
    if not np.all(np.isfinite(a)):
        raise ModelFileError(f'{path}: {key!r} holds NaN or inf: the model is numerically '
                             'broken; retrain')
    return a.astype(np.float64, copy=False)


def _load_mixture(arrays: dict, prefix: str, d: int, covariance_type: str, cf: str,
                  path: Path) -> GaussianMixture:
    wkey = prefix + '_weights'
    if wkey not in arrays:
        raise ModelFileError(f'{path}: missing array {wkey!r} (mixture of CF {cf!r}): the file '
                             'is incomplete; retrain')
    k = arrays[wkey].shape[0] if arrays[wkey].ndim == 1 else -1
    if k < 1:
        raise ModelFileError(f'{path}: {wkey!r} has shape {arrays[wkey].shape}, expected (k,)')
    weights = _float_array(arrays, wkey, (k,), path)
    means = _float_array(arrays, prefix + '_means', (k, d), path)
    cov_shape = covariance_shape(covariance_type, k, d)
    covariances = _float_array(arrays, prefix + '_covariances', cov_shape, path)
    if np.any(weights <= 0.0) or abs(float(weights.sum()) - 1.0) > 1e-6:
        raise ModelFileError(f'{path}: mixture weights of CF {cf!r} ({prefix}) must be positive '
                             f'and sum to 1, got {weights.tolist()}')
    if covariance_type in ('full', 'tied') and not np.allclose(
            covariances, np.swapaxes(covariances, -1, -2), rtol=1e-10, atol=1e-12):
        raise ModelFileError(f'{path}: a covariance of CF {cf!r} ({prefix}) is not symmetric')
    try:
        return GaussianMixture.from_parameters(weights, means, covariances, covariance_type)
    except CFRecognitionError as err:
        raise ModelFileError(f'{path}: a covariance of CF {cf!r} ({prefix}) is not positive '
                             'definite: the model is numerically broken; retrain') from err


def _weakest_mixture_force(labels, mixtures, mean: np.ndarray, scale: np.ndarray) -> str:
    """Free space of a version-1 file, which does not store it: the CF whose mixture has the
    weakest mean force (raw units), the rule version 1's readers applied."""
    f = list(FEATURE_BLOCKS['force'])
    force = [np.linalg.norm((mix.weights_ @ mix.means_)[f] * scale[f] + mean[f])
             for mix in mixtures]
    return labels[int(np.argmin(force))]


def load_model(path, feature_names=FEATURE_NAMES) -> CFModel:
    """Load and validate a model file.

    path : .npz written by :func:`save_model`; feature_names : what the caller extracts (the
    file's must match). Raises ModelFileError naming the problem: missing file, truncated or
    corrupt zip, object (pickle) arrays, wrong format or version, missing key, wrong shapes,
    label/feature mismatch, NaN, non-positive-definite covariance, content hash mismatch.
    """
    path = Path(path)
    arrays = _read_arrays(path)
    for key in _REQUIRED:
        if key not in arrays:
            raise ModelFileError(f'{path}: missing array {key!r}: not a complete cf_recognition '
                                 'model file; retrain')
    meta = loads_json(_text(arrays, 'metadata_json', path), f'{path}: metadata_json',
                      ModelFileError, max_chars=MAX_METADATA_CHARS)
    if not isinstance(meta, dict) or meta.get('format') != FORMAT:
        raise ModelFileError(f'{path}: not a {FORMAT} file (format '
                             f'{meta.get("format") if isinstance(meta, dict) else None!r})')
    version = meta.get('format_version')
    if version not in READ_VERSIONS:
        hint = ('upgrade cf_recognition' if isinstance(version, int) and version > FORMAT_VERSION
                else 'retrain the model with this version')
        raise ModelFileError(f'{path}: model format version {version!r}, this cf_recognition '
                             f'reads versions {", ".join(map(str, READ_VERSIONS))}: {hint}')
    # a Mapping schema gives back a dict
    meta = cast(dict, check(meta, METADATA_SCHEMA, 'metadata', ModelFileError, where=str(path)))
    if version >= 2 and 'training' in meta:
        raise ModelFileError(f'{path}: metadata holds \'training\', a key of format version 1 '
                             f'only, in a version {version} file: the file was edited; retrain')

    labels_arr, names_arr = arrays['labels'], arrays['feature_names']
    for key, a in (('labels', labels_arr), ('feature_names', names_arr)):
        if a.ndim != 1 or a.dtype.kind != 'U' or a.shape[0] == 0:
            raise ModelFileError(f'{path}: {key!r} must be a non-empty 1-D unicode array, got '
                                 f'dtype {a.dtype} shape {a.shape}')
    labels = tuple(labels_arr.tolist())
    names = tuple(names_arr.tolist())
    if list(labels) != list(meta['labels']):
        raise ModelFileError(f'{path}: labels array {labels} disagrees with metadata '
                             f'{tuple(meta["labels"])}: the file is inconsistent; retrain')
    if len(set(labels)) != len(labels):
        raise ModelFileError(f'{path}: duplicate CF labels {labels}')
    if list(names) != list(meta['feature_names']):
        raise ModelFileError(f'{path}: feature_names array disagrees with metadata: the file '
                             'is inconsistent; retrain')
    geometry = None
    if meta.get('contact_geometry') is not None:
        try:
            geometry = ContactGeometryFeatures.from_dict(meta['contact_geometry'])
        except CFRecognitionError as err:
            raise ModelFileError(f'{path}: {err}; retrain') from err
        # the model's own features: the paper's names do not apply
        feature_names = geometry.feature_names
    if feature_names is not None and names != tuple(feature_names):
        raise ModelFileError(f'{path}: model trained on features {names}, but this '
                             f'cf_recognition extracts {tuple(feature_names)}: retrain the model')
    n_cf, d = len(labels), len(names)
    structure = meta['structure']
    if structure not in ('joint', 'per_signal'):
        raise ModelFileError(f'{path}: unknown structure {structure!r}')
    covariance_type = meta.get('covariance_type', 'full')
    if covariance_type not in COVARIANCE_TYPES:
        raise ModelFileError(f'{path}: unknown covariance_type {covariance_type!r} (this '
                             f'cf_recognition reads {COVARIANCE_TYPES})')

    mean = _float_array(arrays, 'feature_mean', (d,), path)
    scale = _float_array(arrays, 'feature_scale', (d,), path)
    if np.any(scale <= 0.0):
        raise ModelFileError(f'{path}: feature_scale must be positive; retrain')
    log_priors = _float_array(arrays, 'log_priors', (n_cf,), path)
    with np.errstate(over='ignore'):   # a huge log prior is refused below, not warned about
        prior_sum = float(np.exp(log_priors).sum())
    if not abs(prior_sum - 1.0) <= 1e-6:
        raise ModelFileError(f'{path}: priors do not sum to 1; retrain')
    ref = _float_array(arrays, 'reference_quaternion_xyzw', (4,), path)
    # the writer stores it normalised; components within 1 first, so the norm cannot overflow
    if not (np.all(np.abs(ref) <= 1.0 + 1e-6) and abs(float(np.sqrt(ref @ ref)) - 1.0) <= 1e-6):
        raise ModelFileError(f'{path}: reference_quaternion_xyzw {ref.tolist()} is not a unit '
                             'quaternion; retrain')
    # per-CF covariance types (files before cross-validated selection hold one for all CFs)
    per_cf_types = meta.get('covariance_types') or {cf: covariance_type for cf in labels}
    if not isinstance(per_cf_types, dict) or set(per_cf_types) != set(labels) or \
            any(t not in COVARIANCE_TYPES for t in per_cf_types.values()):
        raise ModelFileError(f'{path}: metadata covariance_types must map every CF to one '
                             f'of {COVARIANCE_TYPES}; retrain')
    mixtures: list = []  # per CF a mixture (joint) or a row of them (per signal)
    for i, cf in enumerate(labels):
        if structure == 'joint':
            mixtures.append(_load_mixture(arrays, f'gmm_{i}_0', d, per_cf_types[cf], cf, path))
        else:
            mixtures.append([_load_mixture(arrays, f'gmm_{i}_{j}', 1, 'full', cf, path)
                             for j in range(d)])
    thresholds = None
    if 'rejection_log_likelihood' in arrays:
        thresholds = _float_array(arrays, 'rejection_log_likelihood', (n_cf,), path)
    calibration = meta.get('rejection_calibration')
    if calibration is not None and (not isinstance(calibration, dict) or thresholds is None):
        raise ModelFileError(f'{path}: metadata rejection_calibration without rejection '
                             'thresholds (or not a JSON object): the file is inconsistent; '
                             'retrain')

    stored_hash = _text(arrays, HASH_KEY, path)
    actual_hash = content_sha256(arrays)
    if stored_hash != actual_hash:
        raise ModelFileError(f'{path}: content hash mismatch (stored {stored_hash[:12]}, '
                             f'computed {actual_hash[:12]}): the file was modified or corrupted; '
                             're-copy or retrain it')

    free = meta.get('free_space')
    if free is not None and free not in labels:
        raise ModelFileError(f'{path}: metadata free_space {free!r} is not one of the CFs '
                             f'{list(labels)}: the file is inconsistent; retrain')
    if free is None and structure == 'joint':
        free = _weakest_mixture_force(labels, mixtures, mean, scale)
    try:
        classifier = CFClassifier(labels, mean, scale, log_priors, mixtures, structure,
                                  thresholds, free)
        classifier.fit_report_ = list(meta.get('fit_report') or [])
        classifier.rejection_quantile_ = (meta.get('rejection_quantile') if version >= 2 else
                                          dict(meta.get('training') or {}).get(
                                              'rejection_quantile'))
        classifier.rejection_calibration_ = calibration
        classifier.switch_hold_ = None if meta.get('switch_hold') is None else \
            dict(meta['switch_hold'])
        classifier.cv_report_ = None if meta.get('cv') is None else dict(meta['cv'])
        frame = meta.get('pose_frame', 'base')
        training_fixture = meta.get('training_fixture_pose')
        if training_fixture is not None:
            training_fixture = FixturePose.from_values(training_fixture, 'training_fixture_pose')
        extractor = (FeatureExtractor(ref, frame, training_fixture=training_fixture)
                     if geometry is None else
                     ContactGeometryExtractor(geometry, training_fixture=training_fixture))
    except (TypeError, ValueError, KeyError, AttributeError, CFRecognitionError) as err:
        # wrong-typed records in a file whose hash matches (written by hand)
        raise ModelFileError(f'{path}: cannot rebuild the model ({type(err).__name__}: '
                             f'{err}); retrain') from err
    return CFModel(classifier=classifier, extractor=extractor,
                   metadata=dict(meta.get('metadata') or {}), file_hash=stored_hash)
