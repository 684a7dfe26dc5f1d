"""Online registration of the fixture: where is today's stand, judged by the trained mixtures.

A fixture-relative model (:mod:`cf_recognition.core.fixture`) needs the stand's pose. When it is
unknown or wrong, the stand's offset from a starting guess ``F0`` (the configured pose, or the
stand the model was trained on) is a latent parameter of the mixture model,

    phi = (t_x, t_y, t_z, theta)      F(phi) = (c0 + t, R_z(theta) R0)

(translation in the base frame, turn about the vertical), fitted by EM to a sliding window of
samples in contact (docs/architecture.md, "Fixture registration"):

- E-step: responsibilities r_ik of every component k of the contact CFs' mixtures (weighted by
  the CF priors) for each window sample i, from its 12 features under F(phi), the pose
  features' variance widened at first and narrowed update by update (deterministic annealing:
  far from the answer the wrench, which the stand does not change, picks the components);
- which samples are in contact is decided from the wrench alone (each CF's mixture marginalised
  over the pose), so a wrong starting pose cannot hide the contacts;
- M-step: maximise sum_ik r_ik log N(z_i(phi); mu_k, Sigma_k) over phi. The standardised
  features z are linear in t and nearly so in theta, so one Gauss-Newton step solves a 4x4
  weighted least-squares problem in closed form (for theta alone fixed it is exactly the
  weighted least-squares translation). A weak Gaussian prior on phi (``prior_m``, ``prior_deg``)
  keeps it defined when the window does not pin every direction (a single face contact says
  nothing about sliding along the face).

This is EM for a mixture with a shared geometric parameter, as in contact-state estimation with
uncertain geometry (e.g. Gadeyne, Lefebvre and Bruyninckx, "Bayesian hybrid model-state
estimation applied to simultaneous contact formation recognition and geometrical parameter
estimation", IJRR 2005, who use a particle filter over the CF sequence; here the CF is summed
out in the E-step and the geometry is a point estimate). Cost: a window of at most
``window_samples`` samples, updated every ``update_every`` samples.

State: ``converging`` until the estimate has moved less than ``lock_m`` and ``lock_deg`` over
``lock_updates`` consecutive updates with a full enough window; then ``locked``; ``lost`` when a
locked estimate jumps by more than ``lost_m``/``lost_deg`` in one update (it converges again
from there). Until it locks the caller should keep using its configured pose.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from cf_recognition.core.features import (
    FeatureExtractor,
    _quat_conj_multiply,
    quaternion_rotation_vector_deg,
)
from cf_recognition.core.fixture import FixturePose, yaw_quaternion
from cf_recognition.errors import FeatureError

__all__ = ['FixtureRegistration', 'RegistrationSettings']

CONVERGING, LOCKED, LOST = 'converging', 'locked', 'lost'
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class RegistrationSettings:
    """How the registration runs (see the module docstring)."""

    window_samples: int = 600          # samples in contact kept (6 s at 100 Hz)
    stride: int = 1                    # keep every stride-th sample in contact
    update_every: int = 50             # samples between EM updates
    fit_samples: int = 200             # window samples an update fits (evenly spread)
    iterations: int = 2                # EM (Gauss-Newton) iterations per update
    min_samples: int = 150             # window samples before the first update
    prior_m: float = 0.05              # std of the prior on each translation axis (m)
    prior_deg: float = 10.0            # std of the prior on the turn (deg)
    lock_m: float = 0.001              # estimate steady within this (m) ...
    lock_deg: float = 0.2              # ... and this (deg)
    lock_updates: int = 2              # ... over this many consecutive updates
    lost_m: float = 0.01               # a locked estimate that jumps this far is lost ...
    lost_deg: float = 3.0
    #: ... when the jump also raises the window's mean log-likelihood by more than this
    #: (nats per sample): a move of the stand, not a slide along a direction the window's
    #: contacts leave free (there the likelihood hardly changes)
    lost_gain: float = 1.0
    #: deterministic annealing of the E-step: the pose features' variance is widened by
    #: anneal_start^2 (standardised units) at the first update and by half as much at each
    #: next one, so that a stand several centimetres off does not pick the wrong components
    anneal_start: float = 1.0
    anneal_factor: float = 0.5


def _full_covariances(mixture) -> np.ndarray:
    """(k, d, d) covariances of a fitted GaussianMixture of any covariance type."""
    cov = np.asarray(mixture.covariances_, dtype=np.float64)
    k, d = mixture.means_.shape
    kind = mixture.covariance_type
    if kind == 'full':
        return cov
    if kind == 'diag':
        return cov[:, :, None] * np.eye(d)[None]
    if kind == 'tied':
        return np.broadcast_to(cov, (k, d, d)).copy()
    if kind == 'spherical':
        return cov[:, None, None] * np.eye(d)[None]
    raise FeatureError(f'cannot register with covariance type {kind!r}')


class _Scorer:
    """log (w_k N(z; mu_k, Sigma_k)) of stacked components for many samples at once."""

    def __init__(self, means: np.ndarray, covariances: np.ndarray, log_weights: np.ndarray):
        chol = np.linalg.cholesky(covariances)                           # Sigma = L L^T
        eye = np.eye(means.shape[1])
        # precision Cholesky U = L^-T: |U^T (z - mu)|^2 is the Mahalanobis distance
        inv_l = np.linalg.solve(chol, np.broadcast_to(eye, covariances.shape))
        self.precisions = np.einsum('kji,kjl->kil', inv_l, inv_l)
        k, d = means.shape
        self._w = inv_l.transpose(0, 2, 1)                               # (K, d, d): U
        self._stack = self._w.transpose(1, 0, 2).reshape(d, k * d)       # z @ stack
        self._offset = np.einsum('kd,kde->ke', means, self._w).reshape(-1)
        log_det = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        self._const = log_weights - 0.5 * log_det - 0.5 * d * _LOG_2PI
        self._k, self._d = k, d

    def log_joint(self, Z: np.ndarray) -> np.ndarray:
        y = (Z @ self._stack - self._offset).reshape(Z.shape[0], self._k, self._d)
        return self._const[None] - 0.5 * np.einsum('nkd,nkd->nk', y, y)


class FixtureRegistration:
    """Estimate today's fixture pose from samples, for a fixture-relative model.

    Parameters
    ----------
    classifier : fitted CFClassifier with structure 'joint'
    extractor : the model's FeatureExtractor (pose_frame 'fixture')
    initial : FixturePose, the starting guess F0 (default: the extractor's training fixture)
    settings : RegistrationSettings

    Feed samples in stream order with :meth:`add` (one) or run :meth:`track` over arrays.
    ``estimate`` is the current FixturePose, ``state`` one of converging/locked/lost,
    ``offset`` (t (3,) m, theta deg) from F0, ``updates`` how many EM updates ran.
    """

    def __init__(self, classifier, extractor: FeatureExtractor,
                 initial: FixturePose | None = None,
                 settings: RegistrationSettings | None = None):
        if extractor.pose_frame != 'fixture':
            raise FeatureError('fixture registration needs a fixture-relative model (trained '
                               'with a fixture pose)')
        if classifier.structure != 'joint':
            raise FeatureError("fixture registration needs a 'joint' model, not "
                               f'{classifier.structure!r}')
        initial = initial or extractor.training_fixture
        if initial is None:
            raise FeatureError('fixture registration needs a starting fixture pose: the model '
                               'records none; give the fixture pose it should start from')
        self.settings = settings or RegistrationSettings()
        self.initial = initial
        self._extractor = FeatureExtractor(extractor.reference_quaternion_xyzw, 'fixture')
        self._mean = np.asarray(classifier.feature_mean_, dtype=np.float64)
        self._scale = np.asarray(classifier.feature_scale_, dtype=np.float64)
        self._labels = tuple(classifier.labels_)
        log_priors = np.asarray(classifier.log_priors_, dtype=np.float64)
        # free space (the model's, as training took it): its samples do not enter the window
        # and its components not the E-step
        if classifier.free_space_label_ is None:
            raise FeatureError('fixture registration needs to know the model\'s free space, '
                               'which this model does not record: retrain it')
        self._free_cf = self._labels.index(classifier.free_space_label_)
        means, covariances, log_weights, cf_rows = [], [], [], []
        for i, (prior, mix) in enumerate(zip(log_priors, classifier.mixtures_)):
            means.append(mix.means_)
            covariances.append(_full_covariances(mix))
            log_weights.append(prior + np.log(mix.weights_))
            cf_rows.append(np.full(mix.means_.shape[0], i))
        cf_of = np.concatenate(cf_rows)
        self._means_all = np.concatenate(means)                 # (K, 12) standardised
        self._cov_all = np.concatenate(covariances)              # (K, 12, 12)
        self._log_w_all = np.concatenate(log_weights)            # (K,)
        self._cf_all = cf_of
        # wrench-only marginals for the contact decision
        self._wrench_scorer = _Scorer(self._means_all[:, :6], self._cov_all[:, :6, :6],
                                      self._log_w_all)
        contact = cf_of != self._free_cf
        self._means = self._means_all[contact]
        self._cov = self._cov_all[contact]
        self._log_w = self._log_w_all[contact]
        s = self.settings
        self._window: deque = deque(maxlen=s.window_samples)
        self._phi = np.zeros(4)
        self._prior_precision = np.array([1.0 / s.prior_m ** 2] * 3 + [
            1.0 / math.radians(s.prior_deg) ** 2])
        self.state = CONVERGING
        #: once locked: how far the last check update moved from the locked estimate
        self.check_m, self.check_deg, self.check_gain = 0.0, 0.0, 0.0
        self.updates = 0
        self._steady = 0
        self._seen = 0
        self._since_update = 0
        self.estimate = self._pose(self._phi)

    # -- the model of the fixture ----------------------------------------------------------
    def _pose(self, phi: np.ndarray) -> FixturePose:
        from cf_recognition.core.features import quaternion_product
        p = np.asarray(self.initial.position_m) + phi[:3]
        q = quaternion_product(yaw_quaternion(math.degrees(phi[3])), self.initial.quaternion_xyzw)
        x, y, z = (float(v) for v in p)
        qx, qy, qz, qw = (float(v) for v in q)
        return FixturePose((x, y, z), (qx, qy, qz, qw))

    @property
    def offset(self) -> tuple[np.ndarray, float]:
        """(translation (3,) m, turn deg) of the estimate from the starting pose."""
        return self._phi[:3].copy(), math.degrees(self._phi[3])

    def _standardised(self, wrench, position, quaternion, phi) -> np.ndarray:
        """Standardised features (n, 12) of valid samples under F(phi) (no validity checks:
        the window holds samples that passed them)."""
        fixture = self._pose(phi)
        rel_p, rel_q = fixture.relative(position, quaternion)
        X = np.empty((wrench.shape[0], 12))
        X[:, :6] = wrench
        X[:, 6:9] = rel_p
        X[:, 9:] = quaternion_rotation_vector_deg(
            _quat_conj_multiply(self._extractor.reference_quaternion_xyzw, rel_q))
        return (X - self._mean) / self._scale

    def in_contact(self, wrench) -> np.ndarray:
        """Whether each wrench (n, 6) is a contact (its most likely CF by the wrench alone is
        not the free-space one): bool (n,)."""
        z = (np.asarray(wrench, dtype=float).reshape(-1, 6) - self._mean[:6]) / self._scale[:6]
        best = np.argmax(self._wrench_scorer.log_joint(z), axis=1)
        return self._cf_all[best] != self._free_cf

    # -- feeding samples -------------------------------------------------------------------
    @property
    def free_cf(self) -> str:
        """The CF taken for free space (the weakest mean force): its samples are not used."""
        return self._labels[self._free_cf]

    def add(self, wrench, position, quaternion, in_contact: bool | None = None) -> bool:
        """One sample (6,), (3,), (4,) in the base frame; ``in_contact`` as
        :meth:`in_contact` decides it (computed when None, only for the kept samples). True
        when an EM update ran."""
        self._seen += 1
        s = self.settings
        if self._seen % s.stride == 0 and (in_contact if in_contact is not None
                                           else bool(self.in_contact(wrench)[0])):
            row = np.empty(13)
            row[:6], row[6:9], row[9:] = wrench, position, quaternion
            self._window.append(row)
        self._since_update += 1
        if self._since_update >= s.update_every and len(self._window) >= s.min_samples:
            self._since_update = 0
            self.update()
            return True
        return False

    def _mean_loglik(self, scorer, w, p, q, phi) -> float:
        """Mean log-likelihood of window samples under F(phi) (contact components only)."""
        log_joint = scorer.log_joint(self._standardised(w, p, q, phi))
        top = log_joint.max(axis=1, keepdims=True)
        return float(np.mean(top[:, 0] + np.log(np.exp(log_joint - top).sum(axis=1))))

    def pose_in_force(self) -> FixturePose:
        """The fixture pose a caller should use now: the estimate once locked, else F0."""
        return self.estimate if self.state == LOCKED else self.initial

    def track(self, wrench, position, quaternion) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Run over n samples in order; returns the pose in force AT each sample (the estimate
        once locked, else the starting pose, as the node uses it) as positions (n, 3) and
        quaternions (n, 4), and the state at each sample."""
        w = np.asarray(wrench, dtype=float)
        p = np.asarray(position, dtype=float)
        q = np.asarray(quaternion, dtype=float)
        n = w.shape[0]
        contact = self.in_contact(w)
        fp, fq, states = np.empty((n, 3)), np.empty((n, 4)), []
        for i in range(n):
            use = self.pose_in_force()
            fp[i], fq[i] = use.position_m, use.quaternion_xyzw
            states.append(self.state)
            self.add(w[i], p[i], q[i], bool(contact[i]))
        return fp, fq, states

    def update(self) -> None:
        """EM over the window: a few Gauss-Newton M-steps from the current estimate."""
        data = np.asarray(self._window)
        if data.shape[0] > self.settings.fit_samples:
            data = data[np.linspace(0, data.shape[0] - 1, self.settings.fit_samples).astype(int)]
        w, p, q = data[:, :6], data[:, 6:9], data[:, 9:13]
        before = self._phi.copy()
        phi = self._phi.copy()
        s = self.settings
        tau = s.anneal_start * s.anneal_factor ** self.updates
        cov = self._cov.copy()
        if tau > 1e-3:
            cov[:, 6:, 6:] += tau * tau * np.eye(6)
        scorer = _Scorer(self._means, cov, self._log_w)
        P = scorer.precisions                                            # (K, 12, 12)
        P_pose = P[:, 6:, :].reshape(-1, 12)                             # (K*6, 12)
        P_pose_mu = np.einsum('kae,ke->ka', P[:, 6:, :], self._means)    # (K, 6)
        P_pp = P[:, 6:, 6:].reshape(P.shape[0], 36)                      # (K, 36)
        eps = 1e-5
        for _ in range(s.iterations):
            Z = self._standardised(w, p, q, phi)
            log_joint = scorer.log_joint(Z)
            log_joint -= log_joint.max(axis=1, keepdims=True)
            r = np.exp(log_joint)
            r /= r.sum(axis=1, keepdims=True)                                   # (n, K)
            # Jacobian of the pose features (columns 6..11 of z) w.r.t. phi: the position part
            # is -R^T / scale in t (z is affine in t) and nothing moves the orientation but the
            # turn, whose column comes from a difference
            J = np.zeros((Z.shape[0], 6, 4))
            J[:, :3, :3] = -self._pose(phi).rotation.T / self._scale[6:9, None]
            step = np.array([0.0, 0.0, 0.0, eps])
            J[:, :, 3] = (self._standardised(w, p, q, phi + step)[:, 6:] - Z[:, 6:]) / eps
            # sum_k r_ik P_k[pose rows] (mu_k - z_i), then J^T of it, and sum J^T A_i J
            pz = (Z @ P_pose.T).reshape(Z.shape[0], -1, 6)                      # (n, K, 6)
            pulled = np.einsum('nk,nka->na', r, P_pose_mu[None] - pz)           # (n, 6)
            g = np.einsum('nab,na->b', J, pulled) - self._prior_precision * phi
            A = (r @ P_pp).reshape(-1, 6, 6)                                    # (n, 6, 6)
            H = np.einsum('nba,nbd->ad', J, A @ J) + np.diag(self._prior_precision)
            phi = phi + np.linalg.solve(H, g)
        self.updates += 1
        moved_m = float(np.linalg.norm(phi[:3] - before[:3]))
        moved_deg = abs(math.degrees(phi[3] - before[3]))
        s = self.settings
        if self.state == LOCKED:
            # the stand does not move during a run: a locked estimate is kept, and each update
            # starts from it again as a check. A window that pins fewer directions (one or two
            # faces) would otherwise let the estimate creep along the free ones, update by
            # update, each step too small to look like a move. A jump from the locked pose in
            # one update is a move (lost: converge again from the new estimate).
            self.check_m, self.check_deg = moved_m, moved_deg
            self.check_gain = (self._mean_loglik(scorer, w, p, q, phi)
                               - self._mean_loglik(scorer, w, p, q, before))
            if (moved_m > s.lost_m or moved_deg > s.lost_deg) and \
                    self.check_gain > s.lost_gain:
                self._phi, self.estimate = phi, self._pose(phi)
                self.state, self._steady = LOST, 0
            return
        self._phi = phi
        self.estimate = self._pose(phi)
        steady = moved_m <= s.lock_m and moved_deg <= s.lock_deg and \
            len(self._window) >= min(s.window_samples, 2 * s.min_samples)
        self._steady = self._steady + 1 if steady else 0
        if self.state != LOCKED and self._steady >= s.lock_updates:
            self.state = LOCKED
