"""Where the recognizer takes the stand's pose from, for a fixture-relative model.

A model trained with the stand's pose (``extractor.pose_frame == 'fixture'``) needs today's
stand pose to compute its features. The sources, latest first:

- ``registration``: the online estimate (:mod:`cf_recognition.core.registration`), once
  locked; while it converges or is lost, the configured pose (or its starting guess);
- ``parameter`` / ``topic``: the ``fixture_pose`` parameter, the latched fixture topic (the
  later of the two counts from the next sample on);
- ``training stand``: the stand recorded in the model, when no pose came within
  ``fixture_wait_s`` (:meth:`StandPose.assume_training_stand`) or as registration's start.

:meth:`StandPose.bind` is called with every new engine (start and every model reload): the
registration is rebuilt with that model's mixtures and extractor, and an assumed training
stand is the new model's. No rclpy here: the node subscribes, times the wait and publishes.
"""
from __future__ import annotations

from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.registration import LOCKED, FixtureRegistration

#: the sources of :attr:`StandPose.source`
NONE, PARAMETER, TOPIC, REGISTRATION, CONFIGURED, TRAINING_STAND = (
    'none', 'parameter', 'topic', 'registration', 'configured', 'training stand')


class StandPose:
    """The stand's pose for the engine in use: see the module docstring.

    ``configured``: the ``fixture_pose`` parameter (None when empty); ``estimation``: register
    the stand online. The engine is anything with ``fixture_relative``, ``fixture``,
    ``extractor``, ``classifier`` and ``use_fixture(pose)`` (the node's Engine).
    """

    def __init__(self, configured: FixturePose | None, estimation: bool) -> None:
        self.configured = configured
        self.configured_source = PARAMETER if configured is not None else NONE
        self.estimation = estimation
        self.source = NONE
        #: a training stand taken because no pose came in time (a WARN in /diagnostics)
        self.assumed = False
        self.registration: FixtureRegistration | None = None
        self._engine = None

    # ------------------------------------------------------------------------------ state
    @property
    def needed(self) -> bool:
        """The engine in use is fixture-relative and has no stand pose yet."""
        engine = self._engine
        return engine is not None and engine.fixture_relative and engine.fixture is None

    @property
    def training_stand(self) -> FixturePose | None:
        """The stand the engine's model was trained on (None: not recorded)."""
        return None if self._engine is None else self._engine.extractor.training_fixture

    @property
    def assuming_training_stand(self) -> bool:
        """The training stand is in use because no pose came in time."""
        return self.assumed and self.source == TRAINING_STAND

    @property
    def locked(self) -> bool:
        return self.registration is not None and self.registration.state == LOCKED

    # ---------------------------------------------------------------------------- changes
    def bind(self, engine) -> None:
        """Give ``engine`` (a new model, or the first) its stand pose and a registration of
        its own. Raises FeatureError when registration cannot work with the model (the
        caller keeps the previous engine then)."""
        registration = None
        if engine.fixture_relative and self.estimation:
            registration = FixtureRegistration(engine.classifier, engine.extractor,
                                               self.configured)
        self._engine, self.registration = engine, registration
        if not engine.fixture_relative:
            self.source = NONE
            return
        if self.configured is not None:
            self._use(self.configured, self.configured_source)
        elif registration is not None:
            self._use(registration.initial, TRAINING_STAND)
        elif self.assumed and self.training_stand is not None:
            self._use(self.training_stand, TRAINING_STAND)
        else:
            self.source = NONE

    def carry_over(self, engine) -> None:
        """``engine`` is the same model with other post-processing (its fixture copied):
        registration and source stay."""
        self._engine = engine

    def set_configured(self, pose: FixturePose, source: str) -> None:
        """A pose from the parameter or the topic: used from the next sample on (a locked
        registration stays in use; the pose is its fallback)."""
        self.configured, self.configured_source = pose, source
        self.assumed = False
        if self._engine is not None and self._engine.fixture_relative and not self.locked:
            self._use(pose, source)

    def assume_training_stand(self) -> bool:
        """No pose came in time: take the model's training stand if it still needs one.

        True when it was taken now; False when nothing is needed or the model records no
        training stand (then it keeps waiting)."""
        if not self.needed or self.training_stand is None:
            return False
        self.assumed = True
        self._use(self.training_stand, TRAINING_STAND)
        return True

    def add_sample(self, wrench, position, quaternion) -> FixturePose | None:
        """One decided sample for registration; its new estimate (to publish) or None."""
        reg = self.registration
        if reg is None or not reg.add(wrench, position, quaternion):
            return None
        if reg.state == LOCKED:
            self._use(reg.estimate, REGISTRATION)
        elif self.source == REGISTRATION:              # lost: back to the configured pose
            self._use(self.configured or reg.initial, CONFIGURED)
        return reg.estimate

    def _use(self, pose: FixturePose, source: str) -> None:
        self.source = source
        self._engine.use_fixture(pose)
