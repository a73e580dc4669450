"""The controller's parameters (EFL_* gains, MDL_* model) applied to a ``FlightCore``, checked
as the controller would check them. Pure: no IO."""

from __future__ import annotations

import math
from dataclasses import replace

from autopilot.control.euler_fl import XY_LOOPS, EulerFLController, EulerFLGains
from autopilot.core import FlightCore
from autopilot.ekf import EkfConfig
from autopilot.observer import XYObserver
from autopilot.params import ParamError, ParamStore, SetOutcome
from protocols.param_wire import ParamValueT, decode_param_id, value_from_wire
from protocols.vehicle import VehicleConfigError, VehicleParams


def gains_and_model(params: ParamStore, model: VehicleParams,
                    override: dict[str, ParamValueT] | None = None
                    ) -> tuple[EulerFLGains, VehicleParams]:
    """Gains and model (``model`` with the MDL_* values) from the parameters, with
    ``override``; raises ValueError (or VehicleConfigError) where the controller would."""
    v = dict(params.values)
    if override:
        v.update(override)
    gains = EulerFLGains(
        lambda_v=float(v["EFL_LAMBDA_V"]), lambda_p=float(v["EFL_LAMBDA_P"]),
        lam=float(v["EFL_LAM"]), k_v=float(v["EFL_KV"]),
        gamma=(float(v["EFL_GAMMA_P"]), float(v["EFL_GAMMA_Q"]), float(v["EFL_GAMMA_R"])),
        adaptive=bool(v["EFL_ADAPTIVE"]), moment_bound_nm=float(v["EFL_MOM_BOUND"]),
        xy_loop=XY_LOOPS[int(v["EFL_XY_LOOP"])], xy_kp=float(v["EFL_XY_KP"]),
        xy_kv=float(v["EFL_XY_KV"]), xy_tilt_max=float(v["EFL_XY_TILT"]),
        xy_ki=float(v["EFL_XY_KI"]), xy_i_max=float(v["EFL_XY_I_MAX"]),
        z_ki=float(v["EFL_Z_KI"]), z_i_max=float(v["EFL_Z_I_MAX"]),
    )
    model = replace(model, mass=float(v["MDL_MASS"]),
                    inertia=(float(v["MDL_IXX"]), float(v["MDL_IYY"]), float(v["MDL_IZZ"])),
                    arm_length=float(v["MDL_ARM"]))
    return gains, model


LANDED_ONLY = ("EFL_XY_LOOP",)
"""Parameters a PARAM_SET changes only while the vehicle is landed: switching the x/y loop in
flight would step the desired acceleration by the feedback on the whole accumulated error."""


def check_param_set(params: ParamStore, model: VehicleParams, param_id: bytes | str,
                    param_value: float | bytes, param_type: int,
                    landed: bool = True) -> SetOutcome | None:
    """A PARAM_SET of a gain or model value the controller would refuse (zero gain, inertia
    violating the triangle inequality), or of a ``LANDED_ONLY`` one while not ``landed``: the
    refusal, with the current value in the reply, before anything changes. None: the store
    decides."""
    name = decode_param_id(param_id)
    if not (name.startswith(("EFL_", "MDL_")) and name in params.values):
        return None
    try:
        cand = value_from_wire(param_value, param_type)
        if name in LANDED_ONLY and not landed and cand != params.values[name]:
            raise ParamError(f"{name} can be changed only while landed")
        if math.isfinite(cand):  # in its range first: the gains index tables by some
            gains_and_model(params, model, {name: params.spec(name).check(cand)})
    except (ValueError, VehicleConfigError, ParamError) as e:
        return SetOutcome(False, params.value_message(name), str(e))
    return None


def retune(params: ParamStore, flight: FlightCore, model: VehicleParams) -> VehicleParams:
    """Apply the parameters' gains and model to ``flight`` (the controller retuned, a new
    observer when the mass changed, keeping its state); the new model. Raises ValueError (or
    VehicleConfigError) with nothing changed."""
    gains, new = gains_and_model(params, model)
    ctrl = flight.controller
    if isinstance(ctrl, EulerFLController):
        ctrl.retune(new, gains)
    if new.mass != model.mass:
        old = flight.observer
        obs = XYObserver(new)
        obs.reset(old.p_ned_xy, old.v_ned_xy)
        flight.observer = obs
    flight.model = new
    return new


def ekf_config(params: ParamStore, base: EkfConfig | None = None) -> EkfConfig:
    """The EKF's configuration: ``base`` (default ``EkfConfig()``) with the EKF_* and EKF2_*
    parameters."""
    v = params.values
    return replace(
        base if base is not None else EkfConfig(),
        gps_delay_s=float(v["EKF_GPS_DELAY"]), gps_pos_gate=float(v["EKF_GPS_P_GATE"]),
        gps_vel_gate=float(v["EKF_GPS_V_GATE"]), baro_gate=float(v["EKF_BARO_GATE"]),
        heading_gate=float(v["EKF_HDG_GATE"]), gps_pos_noise_m=float(v["EKF_GPS_P_NOISE"]),
        gps_vel_noise_m_s=float(v["EKF_GPS_V_NOISE"]), gps_timeout_s=float(v["EKF_GPS_TOUT"]),
        diverge_time_s=float(v["EKF_DIV_T"]), ev_ctrl=int(v["EKF2_EV_CTRL"]),
        ev_delay_s=float(v["EKF2_EV_DELAY"]) * 1e-3, ev_pos_noise_m=float(v["EKF2_EVP_NOISE"]),
        mag_type=int(v["EKF2_MAG_TYPE"]), gps_hgt=int(v["EKF_GPS_HGT"]),
        output_tau_pos_s=float(v["EKF2_TAU_POS"]), output_tau_vel_s=float(v["EKF2_TAU_VEL"]))
