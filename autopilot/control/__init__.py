"""Controllers behind one interface (``autopilot.control.base.Controller``), chosen by name."""

from __future__ import annotations

from autopilot.control.base import Controller
from protocols.vehicle import VehicleParams

CONTROLLER_NAMES = ("euler-fl",)


def make_controller(name: str, model: VehicleParams, *, adaptive: bool = False,
                    gamma: tuple[float, float, float] | None = None,
                    xy_loop: str = "open") -> Controller:
    """The controller called ``name`` for the model ``model`` (the controller's belief).

    ``gamma``: the adaptation gain per axis; None takes the controller's default for the model.
    ``xy_loop``: ``open`` (the paper) or ``closed`` (the outer x/y loop).
    """
    if name == "euler-fl":
        from autopilot.control.euler_fl import EulerFLController, EulerFLGains

        return EulerFLController(model, EulerFLGains(adaptive=adaptive, gamma=gamma,
                                                     xy_loop=xy_loop))
    raise ValueError(f"unknown controller {name!r}; available: {CONTROLLER_NAMES}")
