"""suitlink: firmware companion and protocol stack for a 17-sensor inertial motion-capture suit.

The rooms are subpackages: ``suitlink.protocol`` (the wire format, sans-IO), ``suitlink.transport``,
``suitlink.fusion``, ``suitlink.emulator`` and ``suitlink.host``. This package itself holds only the
version and the ``suitlink`` command, the one place that may compose emulator and host.
"""

from ._version import __version__

__all__ = ["__version__"]
