"""The cone sweep's moving target, per cycle: `ConeTrack`, `rig.kinematics.cone_motion`
at a constant azimuth rate with what depends only on the cone worked out once.

A fast path: the same operations in the same order as `cone_motion(theta, phi_start +
rate * s, rate)` (phi_ddot = 0), so the same floats, bit for bit
(tests/test_trajectory_cone.py holds it to `cone_motion`); what it saves per cycle is
the sine, cosine and tangent of theta, the azimuth's sine and cosine taken twice, two
calls and a NamedTuple (~2 us of the sweep's step, which runs it every cycle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.program import ConeSweep


@dataclass(frozen=True, slots=True)
class ConeTrack:
    """A `ConeSweep`'s constants: sin, cos and tan of theta, the start azimuth (rad),
    the rate (rad/s) and the time on the cone (s, `ConeSweep.sweep_duration_s`)."""

    sin_theta: float
    cos_theta: float
    tan_theta: float
    phi_start_rad: float
    phi_rate_rad_s: float
    sweep_duration_s: float

    @classmethod
    def of(cls, cone: ConeSweep) -> ConeTrack:
        theta = cone.theta_rad
        return cls(
            math.sin(theta),
            math.cos(theta),
            math.tan(theta),
            cone.phi_start_rad,
            cone.phi_rate_rad_s,
            cone.sweep_duration_s,
        )

    def state_at(self, s: float) -> tuple[float, float, float, float, float, float]:
        """(alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot) at s seconds on the
        cone (rad, rad/s, rad/s^2): `cone_motion`'s arithmetic, term for term."""
        st, tt = self.sin_theta, self.tan_theta
        rate = self.phi_rate_rad_s
        phi = self.phi_start_rad + rate * s
        sp, cp = math.sin(phi), math.cos(phi)
        alpha = math.asin(st * cp)  # alpha_beta_from_theta_phi
        beta = math.atan2(st * sp, self.cos_theta)
        ca, sa = math.cos(alpha), math.sin(alpha)
        # cone_motion's phi_ddot terms (phi_ddot = 0) kept: x + 0.0 and 0.0 - x decide
        # the sign of a zero as there
        u_dot = -st * sp * rate
        u_ddot = -st * (cp * rate * rate + sp * 0.0)
        alpha_dot = u_dot / ca
        alpha_ddot = (u_ddot + sa * alpha_dot * alpha_dot) / ca
        v = tt * sp
        v_dot = tt * cp * rate
        v_ddot = tt * (cp * 0.0 - sp * rate * rate)
        w = 1.0 + v * v
        beta_dot = v_dot / w
        beta_ddot = v_ddot / w - 2.0 * v * v_dot * v_dot / (w * w)
        return alpha, beta, alpha_dot, beta_dot, alpha_ddot, beta_ddot
