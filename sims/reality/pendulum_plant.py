"""The rig's physics, one control step (or substep) at a time: the pymunk space of the pendulum and the
plant that drives it, which ``run_episode`` (``sims.reality.pendulum``) and the serial emulator
(``hardware.emulator``) both use, so the physics is written once."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pymunk
from pymunk._chipmunk import lib as _chipmunk

# ``setup`` arguments are ``sims.reality.pendulum.EpisodeSetup``s; that module imports this one, so the
# name appears in annotations only.


def build_rig(setup: EpisodeSetup) -> tuple[pymunk.Space, pymunk.Body]:  # noqa: F821
    """The pendulum at rest at ``setup.model.initial_angle``: its space and its (only dynamic) body."""
    model = setup.model
    length, angle = model.com_distance, model.initial_angle
    space = pymunk.Space()
    space.gravity = (0.0, -model.gravity)
    # One joint and no contacts: a second solver iteration changed nothing measurable, so one is enough.
    space.iterations = 1
    body = pymunk.Body(model.mass, setup.inertia - model.mass * length**2)
    body.position = (length * math.cos(angle), length * math.sin(angle))
    body.angle = angle
    joint = pymunk.PivotJoint(space.static_body, body, (0.0, 0.0), (-length, 0.0))
    joint.error_bias = 0.0
    space.add(body, joint)
    return space, body


def _space_is_settled(space: pymunk.Space) -> bool:
    """Whether ``Space.step`` would do nothing but step chipmunk's space: no bodies waiting for their mass
    check, nothing queued to add or remove, no post-step callbacks, not the threaded solver."""
    return not (
        space.threaded
        or space._bodies_to_check
        or space._add_later
        or space._remove_later
        or space._post_step_callbacks
    )


class PendulumPlant:
    """The rig driven one control step (or one substep) at a time: the physics of ``run_episode``.

    ``run_episode`` and the serial emulator (``hardware.emulator``) both drive this class, so the rig's
    physics is written once. ``advance(command, n)`` runs ``n`` substeps with ``command`` as the current
    the host has latched: it reaches the current loop ``setup.latency_substeps`` substeps later, then
    follows it with the lag. ``step(command)`` is one control step of ``setup.substeps`` substeps.
    ``measure()`` is what the controller sees: the angle after the encoder and, as the motor driver's
    velocity, the angle's change over the last control step divided by ``dt``, plus fresh noise (one draw
    from the generator per call, so measure exactly once per step to reproduce ``run_episode``).
    """

    def __init__(self, setup: EpisodeSetup, rng: np.random.Generator):  # noqa: F821
        self.setup = setup
        self.substep_dt = setup.model.dt / setup.substeps
        tau_i = setup.current_time_constant
        self._current_lag = 1.0 - math.exp(-self.substep_dt / tau_i) if tau_i > 0 else 1.0
        self.reset(rng)

    def reset(self, rng: np.random.Generator) -> None:
        """Back to rest at ``setup.model.initial_angle`` with no current and no command in flight; the
        velocity noise is drawn from ``rng`` from now on."""
        setup = self.setup
        self.space, self.body = build_rig(setup)
        self.current = 0.0
        self._rng = rng
        # Commands latched but not yet arrived at the current loop, oldest first; none before the start.
        self._in_flight: deque[float] = deque([0.0] * setup.latency_substeps)
        # The angle after each of the last ``substeps`` substeps, and the one before them.
        self._recent_angles = deque([self.body.angle] * (setup.substeps + 1), maxlen=setup.substeps + 1)

    def advance(self, command: float, substeps: int) -> None:
        """Run ``substeps`` substeps with ``command`` (A) latched by the host."""
        setup, body, space = self.setup, self.body, self.space
        torque_constant, viscous = setup.model.torque_constant, setup.model.viscous_friction
        coulomb, smoothing_speed = setup.coulomb_friction, setup.coulomb_smoothing_speed
        in_flight, recent_angles, lag, substep_dt = (
            self._in_flight,
            self._recent_angles,
            self._current_lag,
            self.substep_dt,
        )
        # Chipmunk's own functions, which pymunk's properties and Space.step call: the same physics
        # without pymunk's per-call Python bookkeeping (half an episode's time); that bookkeeping only
        # matters while the space has pending work, and then Space.step does it (``_space_is_settled``).
        c_space, c_body = space._space, body._body
        settled = _space_is_settled(space)
        current = self.current
        for _ in range(substeps):
            in_flight.append(command)
            current += (in_flight.popleft() - current) * lag
            velocity = _chipmunk.cpBodyGetAngularVelocity(c_body)
            _chipmunk.cpBodySetTorque(
                c_body,
                torque_constant * current
                - viscous * velocity
                - coulomb * math.tanh(velocity / smoothing_speed),
            )
            if settled:
                _chipmunk.cpSpaceStep(c_space, substep_dt)
            else:
                space.step(substep_dt)
                settled = _space_is_settled(space)
            recent_angles.append(_chipmunk.cpBodyGetAngle(c_body))
        self.current = current

    def step(self, command: float) -> None:
        """One control step with ``command`` (A) latched at its start."""
        self.advance(command, self.setup.substeps)

    def measure(self) -> tuple[float, float]:
        """(angle, velocity) as the controller sees them now, in rad and rad/s."""
        setup = self.setup
        angle = self.body.angle
        resolution = setup.encoder_resolution
        measured_angle = float(resolution * np.rint(angle / resolution)) if resolution > 0 else angle
        velocity = (angle - self._recent_angles[0]) / setup.model.dt
        return measured_angle, velocity + setup.velocity_noise * self._rng.standard_normal()


class ReferencePlant(PendulumPlant):
    """``PendulumPlant`` through pymunk's public API only (its properties and ``Space.step``), as it was
    written before the direct chipmunk calls: the reference the fast path is tested against bit for bit,
    and the *before* path of ``ges-drs bench trainer --preset dashboard``."""

    def advance(self, command: float, substeps: int) -> None:
        setup, body = self.setup, self.body
        model = setup.model
        current = self.current
        for _ in range(substeps):
            self._in_flight.append(command)
            current += (self._in_flight.popleft() - current) * self._current_lag
            velocity = body.angular_velocity
            body.torque = (
                model.torque_constant * current
                - model.viscous_friction * velocity
                - setup.coulomb_friction * math.tanh(velocity / setup.coulomb_smoothing_speed)
            )
            self.space.step(self.substep_dt)
            self._recent_angles.append(body.angle)
        self.current = current
