"""fpev-can: slip ratio estimation and control for in-wheel-motor EVs over CAN."""

__version__ = "0.1.0"
