"""Controllers: the backstepping cascade of Section 4.2 (position, attitude, allocation, rotors)."""

from qsim.control.backstepping import (
    Backstepping,
    Command,
    ControlInput,
    ControllerConfig,
    ControllerGains,
    Reference,
)

__all__ = ["Backstepping", "Command", "ControlInput", "ControllerConfig", "ControllerGains", "Reference"]
