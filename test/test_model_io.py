"""Model files: bit-identical round trip, and a specific message for every bad file."""
from __future__ import annotations

import io
import json
import os
import stat
import zipfile

import numpy as np
import pytest

from cf_recognition.core.features import FEATURE_NAMES, FeatureExtractor
from cf_recognition.core.model_io import (
    CFModel,
    content_sha256,
    load_model,
    model_to_arrays,
    save_model,
    write_arrays,
)
from cf_recognition.errors import ModelFileError
from cf_recognition.training import BIC, PAPER, CrossValidation, Fixed, fit_classifier


def _data(seed=0, n=300):
    rng = np.random.default_rng(seed)
    labels = ('fs', 'v-f', 'f-f')
    X = np.vstack([rng.normal(i, 1.0 + i, (n, 12)) * [10, 10, 10, 1, 1, 1, .01, .01, .01, 5, 5, 5]
                   for i in range(3)])
    return X, np.repeat(labels, n)


def _model(structure='joint', covariance_type='full', selection=None, quantile=None, seed=0):
    X, y = _data()
    recipe = PAPER.replace(structure=structure, rejection_quantile=quantile, seed=seed,
                           selection=selection or Fixed(3, covariance_type))
    clf = fit_classifier(X, y, recipe=recipe)
    quats = np.random.default_rng(1).normal(size=(20, 4))
    return CFModel(clf, FeatureExtractor.fitted(quats),
                   {'bags': ['a.mcap'], 'note': 'test', 'n': 3}), X


@pytest.mark.parametrize('structure,covariance_type,extra', [
    ('joint', 'full', {}), ('joint', 'tied', {}), ('joint', 'diag', {}),
    ('joint', 'spherical', {}), ('per_signal', 'full', {}),
    ('joint', 'full', {'selection': CrossValidation(max_components=3), 'quantile': 0.01}),
    ('per_signal', 'full', {'selection': BIC(max_components=3)}),
])
def test_round_trip_is_bit_identical(tmp_path, structure, covariance_type, extra):
    model, X = _model(structure, covariance_type, **extra)
    path = save_model(model, tmp_path / 'sub' / 'model.npz')
    assert [p.name for p in path.parent.iterdir()] == ['model.npz']  # no temp file left
    loaded = load_model(path)
    a, b = model.classifier, loaded.classifier
    assert loaded.labels == model.labels == ('f-f', 'fs', 'v-f')
    assert np.array_equal(a.log_likelihoods(X), b.log_likelihoods(X))
    assert np.array_equal(a.log_posterior(X), b.log_posterior(X))
    assert np.array_equal(a.predict(X), b.predict(X))
    assert np.array_equal(a.log_likelihoods_one(X[7]), b.log_likelihoods_one(X[7]))
    assert np.array_equal(loaded.extractor.reference_quaternion_xyzw,
                          model.extractor.reference_quaternion_xyzw)
    assert loaded.metadata == model.metadata
    assert loaded.model_id == model.model_id and len(model.model_id) == 12
    assert b.n_components_ == a.n_components_
    assert b.fit_report_ == a.fit_report_
    assert b.covariance_types_ == a.covariance_types_ and b.structure == a.structure
    assert b.free_space_label_ == a.free_space_label_ == 'fs'
    if a.rejection_thresholds_ is None:
        assert b.rejection_thresholds_ is None
    else:
        assert np.array_equal(a.rejection_thresholds_, b.rejection_thresholds_)
        assert np.array_equal(a.is_unknown(a.log_likelihoods(X)),
                              b.is_unknown(b.log_likelihoods(X)))
    # saving the loaded model again gives the same content
    assert content_sha256(model_to_arrays(loaded)) == content_sha256(model_to_arrays(model))


def test_model_id_changes_with_content():
    model, _ = _model()
    other, _ = _model(seed=5)
    assert model.model_id != other.model_id
    first = model.model_id
    model.metadata['note'] = 'changed'
    assert model.model_id != first


@pytest.fixture(scope='module')
def saved(tmp_path_factory):
    model, _ = _model()
    path = tmp_path_factory.mktemp('model') / 'model.npz'
    save_model(model, path)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {key: npz[key] for key in npz.files}
    return path, arrays


def _write(tmp_path, arrays, rehash=True, name='bad.npz'):
    arrays = dict(arrays)
    if rehash:
        arrays['content_sha256'] = np.array(content_sha256(arrays), dtype=np.str_)
    return write_arrays(arrays, tmp_path / name)


def _meta(arrays):
    return json.loads(str(arrays['metadata_json'][()]))


def _with_meta(arrays, **changes):
    meta = _meta(arrays)
    meta.update(changes)
    out = dict(arrays)
    out['metadata_json'] = np.array(json.dumps(meta, sort_keys=True), dtype=np.str_)
    return out


def test_wrong_version(tmp_path, saved):
    path = _write(tmp_path, _with_meta(saved[1], format_version=3))
    with pytest.raises(ModelFileError, match='format version 3.*reads versions 1, 2: upgrade'):
        load_model(path)
    path = _write(tmp_path, _with_meta(saved[1], format='something.else'))
    with pytest.raises(ModelFileError, match='not a cf_recognition.model file'):
        load_model(path)


def test_missing_key(tmp_path, saved):
    arrays = dict(saved[1])
    del arrays['feature_scale']
    with pytest.raises(ModelFileError, match="missing array 'feature_scale'"):
        load_model(_write(tmp_path, arrays))
    arrays = dict(saved[1])
    del arrays['gmm_2_0_covariances']
    with pytest.raises(ModelFileError, match="missing array 'gmm_2_0_covariances'"):
        load_model(_write(tmp_path, arrays))


def test_wrong_shapes(tmp_path, saved):
    arrays = dict(saved[1])
    arrays['gmm_1_0_means'] = arrays['gmm_1_0_means'][:, :11]
    with pytest.raises(ModelFileError, match=r"'gmm_1_0_means' has shape \(3, 11\), expected "
                                             r'\(3, 12\)'):
        load_model(_write(tmp_path, arrays))
    arrays = dict(saved[1])
    arrays['log_priors'] = arrays['log_priors'][:2]
    with pytest.raises(ModelFileError, match="'log_priors' has shape"):
        load_model(_write(tmp_path, arrays))


def test_label_and_feature_mismatch(tmp_path, saved):
    arrays = dict(saved[1])
    arrays['labels'] = np.array(['f-f', 'fs', 'e-f'])
    with pytest.raises(ModelFileError, match='labels array .* disagrees with metadata'):
        load_model(_write(tmp_path, arrays))
    with pytest.raises(ModelFileError, match='trained on features .* but this cf_recognition '
                                             'extracts'):
        load_model(saved[0], feature_names=FEATURE_NAMES[:9] + ('roll', 'pitch', 'yaw'))


def test_nan(tmp_path, saved):
    arrays = dict(saved[1])
    means = arrays['gmm_0_0_means'].copy()
    means[1, 4] = np.nan
    arrays['gmm_0_0_means'] = means
    with pytest.raises(ModelFileError, match="'gmm_0_0_means' holds NaN or inf"):
        load_model(_write(tmp_path, arrays))


def test_non_positive_definite_covariance(tmp_path, saved):
    arrays = dict(saved[1])
    cov = arrays['gmm_1_0_covariances'].copy()
    cov[2] = -np.eye(12)
    arrays['gmm_1_0_covariances'] = cov
    with pytest.raises(ModelFileError, match="covariance of CF 'fs' .* not positive definite"):
        load_model(_write(tmp_path, arrays))


def test_bad_weights(tmp_path, saved):
    arrays = dict(saved[1])
    arrays['gmm_0_0_weights'] = arrays['gmm_0_0_weights'] * 0.5
    with pytest.raises(ModelFileError, match="weights of CF 'f-f' .* sum to 1"):
        load_model(_write(tmp_path, arrays))


def test_hash_mismatch(tmp_path, saved):
    arrays = dict(saved[1])
    arrays['feature_mean'] = arrays['feature_mean'] + 1e-9
    with pytest.raises(ModelFileError, match='content hash mismatch'):
        load_model(_write(tmp_path, arrays, rehash=False))


def test_truncated_and_corrupt_files(tmp_path, saved):
    data = saved[0].read_bytes()
    truncated = tmp_path / 'truncated.npz'
    truncated.write_bytes(data[:len(data) // 2])
    with pytest.raises(ModelFileError, match='truncated or corrupt') as info:
        load_model(truncated)
    assert isinstance(info.value.__cause__, zipfile.BadZipFile)
    # flip bytes inside the stored (uncompressed) covariance data: the zip CRC catches it
    offset = data.index(b'gmm_1_0_covariances.npy') + 300
    corrupt = tmp_path / 'corrupt.npz'
    corrupt.write_bytes(data[:offset] + bytes(b ^ 0xFF for b in data[offset:offset + 8])
                        + data[offset + 8:])
    with pytest.raises(ModelFileError, match='truncated or corrupt'):
        load_model(corrupt)
    text = tmp_path / 'text.npz'
    text.write_text('not a model')
    with pytest.raises(ModelFileError, match='truncated or corrupt'):
        load_model(text)
    with pytest.raises(ModelFileError, match='no model file at .*train one'):
        load_model(tmp_path / 'absent.npz')


class _Payload:
    """Unpickling this would create a marker file: the loader must never do it."""

    marker = None

    def __reduce__(self):
        return (open, (str(self.marker), 'w'))


def test_object_array_refused_without_unpickling(tmp_path, saved):
    marker = tmp_path / 'unpickled'
    _Payload.marker = marker
    arrays = dict(saved[1])
    buf = io.BytesIO()
    payload = np.empty(1, dtype=object)
    payload[0] = _Payload()
    np.savez(buf, **arrays, metadata_extra=payload)
    path = tmp_path / 'pickled.npz'
    path.write_bytes(buf.getvalue())
    with pytest.raises(ModelFileError, match="'metadata_extra' has dtype object .* refused "
                                             'without unpickling'):
        load_model(path)
    assert not marker.exists()
    # a bare pickle (not an npz at all) is refused too
    import pickle
    raw = tmp_path / 'raw.npz'
    raw.write_bytes(pickle.dumps(_Payload()))
    with pytest.raises(ModelFileError):
        load_model(raw)
    assert not marker.exists()


def test_unknown_optional_array_is_kept_compatible(tmp_path, saved):
    arrays = dict(saved[1])
    arrays['some_future_option'] = np.arange(3.0)
    loaded = load_model(_write(tmp_path, arrays))  # readers ignore keys they do not know
    assert loaded.labels == ('f-f', 'fs', 'v-f')


def test_unserialisable_metadata_is_refused(tmp_path):
    model, _ = _model()
    model.metadata['when'] = object()
    with pytest.raises(ModelFileError, match='not JSON-serialisable'):
        save_model(model, tmp_path / 'm.npz')
    assert not (tmp_path / 'm.npz').exists()


def test_rejection_thresholds_round_trip(tmp_path):
    model, X = _model(structure='per_signal', quantile=0.001)
    path = save_model(model, tmp_path / 'reject.npz')
    with np.load(path, allow_pickle=False) as npz:
        stored = npz['rejection_log_likelihood']
    assert np.array_equal(stored, model.classifier.rejection_thresholds_)
    loaded = load_model(path).classifier
    far = X[:50] + 1e3
    assert np.array_equal(loaded.rejection_thresholds_, model.classifier.rejection_thresholds_)
    assert loaded.is_unknown(loaded.log_likelihoods(far)).all()
    assert np.array_equal(loaded.predict(far, reject_unknown=True),
                          model.classifier.predict(far, reject_unknown=True))
    # a model without thresholds has no such array and loads with None
    plain, _ = _model()
    with np.load(save_model(plain, tmp_path / 'plain.npz'), allow_pickle=False) as npz:
        assert 'rejection_log_likelihood' not in npz.files
    assert load_model(tmp_path / 'plain.npz').classifier.rejection_thresholds_ is None


@pytest.mark.parametrize('umask,mode', [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_model_file_mode_follows_the_umask(tmp_path, umask, mode):
    """Written through a temp file (0600 by default), the model still gets 0666 & ~umask."""
    model, _ = _model()
    previous = os.umask(umask)
    try:
        path = save_model(model, tmp_path / 'model.npz')
    finally:
        os.umask(previous)
    assert stat.S_IMODE(path.stat().st_mode) == mode
    assert load_model(path).model_id == model.model_id


def test_a_loaded_model_keeps_its_files_id(tmp_path):
    """The id a node reports is the file's stored hash, not a re-serialisation of what this
    version rebuilt from it (which may write the metadata differently)."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 12))
    clf = fit_classifier(X, np.repeat(['a', 'b'], 30), recipe=PAPER.replace(selection=Fixed(1)))
    path = save_model(CFModel(clf, FeatureExtractor(), {}), tmp_path / 'm.npz')
    with np.load(path, allow_pickle=False) as arrays:
        stored = str(arrays['content_sha256'])
    loaded = load_model(path)
    loaded.metadata['added_after_loading'] = True
    assert loaded.model_id == stored[:12]
