"""Controllers behind one interface (``autopilot.control.base.Controller``)."""
