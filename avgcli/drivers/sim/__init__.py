"""The simulator driver (the embedded default). See docs/sim.md."""

from avgcli.drivers.sim.driver import SimDriver

__all__ = ["SimDriver"]
