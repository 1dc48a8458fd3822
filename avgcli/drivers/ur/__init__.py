"""The ``ur`` driver: a Universal Robots UR5 / UR5e cell, or its kinematic twin.

Registered under the ``avgcli.drivers`` entry point (``ur = "avgcli.drivers.ur:URDriver"``):
the worked example of a driver plugin. See docs/drivers.md.
"""

from avgcli.drivers.ur.driver import URDriver

__all__ = ["URDriver"]
