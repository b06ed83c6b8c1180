"""mauv — modelling, simulation and control of micro autonomous underwater vehicles.

See ``docs/architecture.md`` for the rooms and the data flow, ``docs/model.md`` for every model
term and its source.
"""

from mauv.core.config import enable_x64, use_cpu_cores

enable_x64()
use_cpu_cores()

__version__ = "0.1.0"
