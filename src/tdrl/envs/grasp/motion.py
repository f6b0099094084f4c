"""Moving objects for `PandaGraspEnv(motion="handover")`: a hand carrying the object.

Trajectory model (all offsets relative to the object's settled pose at reset, t = 0):

- The hand moves the object through a chain of waypoints. Each waypoint lies in a disc of
  radius `HandoverConfig.reach` around the start (horizontally), at a height `lift` above the
  table rest, turned by a yaw within ±`yaw_deg` about the vertical through the object's centre.
  Consecutive waypoints are at least `min_step` apart.
- Between waypoints the offset follows a minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵
  (τ ∈ [0, 1]): it starts and ends at rest, as human reaching does. A segment's duration is
  the longer of distance / v̄ and |Δyaw| / ω̄, with the mean speed v̄ drawn per segment from
  `speed` and the mean turn rate ω̄ = `turn_rate_deg`; the peak speed of a minimum-jerk move
  is 1.875 v̄, so with the defaults the object never moves faster than 1.875 × 5 = 9.4 cm/s or
  turns faster than 1.875 × 30 = 56°/s.
- After each segment the hand pauses with probability `pause_prob` for U(`pause_s`) seconds.
- Past the last waypoint (the chain covers `duration_s`) the object stays where it is.

Every draw comes from the env's ``np_random`` at reset, so ``reset(seed=s)`` gives the same
trajectory (tested). The env holds the object kinematically on this path (pose and velocity set
after every physics step, so it neither falls nor yields to the fingers) until the gripper has
closed, then lets go: from then on the object obeys physics and must be held by the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdrl.envs.grasp import geometry as geo

MOTIONS = ("none", "handover")
"""The valid values of the env's ``motion`` argument."""

_PEAK_OVER_MEAN = 1.875  # max of ds/dτ for the minimum-jerk profile


@dataclass(frozen=True)
class HandoverConfig:
    """Parameters of the hand's trajectory (see the module docstring for the model)."""

    speed: tuple[float, float] = (0.02, 0.05)
    """Range of each segment's mean speed, m/s (peak speed is 1.875× the mean)."""
    reach: float = 0.08
    """Largest horizontal distance of a waypoint from the start, metres."""
    lift: tuple[float, float] = (0.0, 0.04)
    """Range of a waypoint's height above the object's rest height, metres."""
    yaw_deg: float = 30.0
    """Largest yaw of a waypoint relative to the start, degrees."""
    turn_rate_deg: float = 30.0
    """Mean turn rate of a segment, degrees per second (peak 1.875× this)."""
    min_step: float = 0.03
    """Shortest horizontal distance between consecutive waypoints, metres."""
    pause_prob: float = 0.5
    """Probability of a pause after each segment."""
    pause_s: tuple[float, float] = (0.2, 0.6)
    """Range of a pause's length, seconds."""
    duration_s: float = 4.0
    """The waypoint chain covers at least this long (the episode plus its close-and-lift)."""

    def __post_init__(self) -> None:
        lo, hi = self.speed
        if not 0.0 < lo <= hi <= 0.3:
            raise ValueError(f"handover speed={self.speed} must satisfy 0 < lo ≤ hi ≤ 0.3 m/s")
        if not 0.0 <= self.min_step < self.reach <= 0.2:
            raise ValueError(f"handover reach={self.reach} must lie in (min_step={self.min_step}"
                             ", 0.2] m: the arm cannot follow the object further")
        if not 0.0 <= self.lift[0] <= self.lift[1] <= 0.2:
            raise ValueError(f"handover lift={self.lift} must satisfy 0 ≤ lo ≤ hi ≤ 0.2 m")
        if not 0.0 <= self.pause_prob <= 1.0:
            raise ValueError(f"handover pause_prob={self.pause_prob} must lie in [0, 1]")

    @property
    def max_speed(self) -> float:
        """The fastest the object ever moves, m/s."""
        return _PEAK_OVER_MEAN * self.speed[1]

    @property
    def max_turn_rate(self) -> float:
        """The fastest the object ever turns, rad/s."""
        return _PEAK_OVER_MEAN * np.deg2rad(self.turn_rate_deg)


def _min_jerk(tau: float) -> tuple[float, float]:
    """s(τ) and ds/dτ of the minimum-jerk profile, τ clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5,
            30 * tau**2 - 60 * tau**3 + 30 * tau**4)


class HandoverMotion:
    """One episode's trajectory: offsets from the start pose as a function of time.

    ``knots`` (K, 4) holds (x, y, z, yaw) offsets of the waypoints, ``times`` (K,) when each
    is reached; a pause is two equal knots.
    """

    def __init__(self, config: HandoverConfig, rng: np.random.Generator) -> None:
        self.config = config
        knots = [np.zeros(4)]
        times = [0.0]
        yaw_max = np.deg2rad(config.yaw_deg)
        turn_rate = np.deg2rad(config.turn_rate_deg)
        while times[-1] < config.duration_s:
            prev = knots[-1]
            for _ in range(100):  # rejection: the next waypoint far enough from this one
                radius = config.reach * np.sqrt(rng.uniform())  # uniform over the disc
                phi = rng.uniform(-np.pi, np.pi)
                xy = radius * np.array([np.cos(phi), np.sin(phi)])
                if np.linalg.norm(xy - prev[:2]) >= config.min_step:
                    break
            z = rng.uniform(*config.lift)
            yaw = rng.uniform(-yaw_max, yaw_max)
            knot = np.array([xy[0], xy[1], z, yaw])
            speed = rng.uniform(*config.speed)
            distance = float(np.linalg.norm(knot[:3] - prev[:3]))
            duration = max(distance / speed, abs(yaw - prev[3]) / turn_rate, 0.2)
            knots.append(knot)
            times.append(times[-1] + duration)
            if rng.uniform() < config.pause_prob:
                knots.append(knot.copy())
                times.append(times[-1] + rng.uniform(*config.pause_s))
        self.knots = np.array(knots)
        self.times = np.array(times)

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(x, y, z, yaw) offset (4,) at time ``t`` seconds, and its time derivative (4,)."""
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        if k >= len(self.times) - 1:
            return self.knots[-1].copy(), np.zeros(4)
        k = max(k, 0)
        span = self.times[k + 1] - self.times[k]
        s, ds = _min_jerk((t - self.times[k]) / span)
        delta = self.knots[k + 1] - self.knots[k]
        return self.knots[k] + s * delta, ds / span * delta

    def pose(self, start: np.ndarray, centre: np.ndarray, t: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """T_world_object (4, 4) at time ``t`` for an object whose pose at t = 0 was ``start``
        (4, 4), turning about the vertical through ``centre`` (3,); and its linear (3,) and
        angular (3,) velocity in the world frame."""
        off, rate = self.offset(t)
        yaw = geo.rotvec_to_matrix(np.array([0.0, 0.0, off[3]]))
        pose = np.eye(4)
        pose[:3, :3] = yaw @ start[:3, :3]
        pivot = centre + off[:3]
        pose[:3, 3] = pivot + yaw @ (start[:3, 3] - centre)
        # v = ṗivot + ω × (p − pivot), ω about the vertical
        omega = np.array([0.0, 0.0, rate[3]])
        linear = rate[:3] + np.cross(omega, pose[:3, 3] - pivot)
        return pose, linear, omega
