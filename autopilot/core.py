"""What the autopilot runs every control tick, the same in-process and in the autopilot process.

``FlightCore`` composes one controller (any ``Controller``), the open-loop x/y observer and the
mixer. It takes the attitude and altitude the estimator (or truth) provides and returns rotor
commands. The observer integrates the thrust actually commanded to the rotors.
"""

from __future__ import annotations

import numpy as np

from autopilot.control.base import Controller, Measurement, Setpoint
from autopilot.mixer import Mixer, MixResult
from autopilot.observer import XYObserver
from protocols.types import F64Array
from protocols.vehicle import VehicleParams


class FlightCore:
    def __init__(self, controller: Controller, model: VehicleParams) -> None:
        self.controller = controller
        self.model = model
        self.observer = XYObserver(model)
        self.mixer = Mixer(model)
        self.meas = Measurement()
        self.last_mix: MixResult | None = None

    def reset(self, t: float, ypr: F64Array, p_ned: F64Array) -> None:
        """Start at rest at ``p_ned`` (the observer's known initial position)."""
        self.observer.reset(p_ned_xy=(float(p_ned[0]), float(p_ned[1])), v_ned_xy=(0.0, 0.0))
        m = self.meas
        m.ypr[:] = ypr
        m.ypr_rate[:] = 0.0
        m.omega_frd[:] = 0.0
        m.p_ned[:] = p_ned
        m.v_ned[:] = 0.0
        self.controller.reset(t, m)

    def step(self, t: float, dt: float, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
             z_ned_m: float, vz_ned_m_s: float, sp: Setpoint) -> MixResult:
        """One control tick: measurement -> controller -> mixer -> observer."""
        m = self.meas
        m.ypr[:] = ypr
        m.ypr_rate[:] = ypr_rate
        m.omega_frd[:] = omega_frd
        m.p_ned[0:2] = self.observer.p_ned_xy
        m.p_ned[2] = z_ned_m
        m.v_ned[0:2] = self.observer.v_ned_xy
        m.v_ned[2] = vz_ned_m_s
        u = self.controller.update(t, dt, m, sp)
        mix = self.mixer.mix(u)
        self.observer.update(dt, ypr, float(mix.u_achieved[0]))
        self.last_mix = mix
        return mix

    @property
    def belief_p_ned(self) -> F64Array:
        """The autopilot's position belief: observer x, y and the measured z."""
        p = np.empty(3)
        p[0:2] = self.observer.p_ned_xy
        p[2] = self.meas.p_ned[2]
        return p
