"""The world the vehicle moves in: pipe networks and channels (``docs/world.md``).

- :mod:`mauv.world.network`: the world TOML format, its checks, the graph and the centerline
  primitives (``load_world``, ``Network``).
- :mod:`mauv.world.geometry`: the primitives as a jittable pytree and the wall query
  (``WorldGeometry``, ``query`` → ``WallQuery``).

Import rule (``docs/architecture.md``): ``world/`` imports ``core/`` and ``vehicle/`` only.
"""

from mauv.world.geometry import WallQuery, WorldGeometry, clearance, query
from mauv.world.network import Network, list_worlds, load_world

__all__ = ["Network", "WallQuery", "WorldGeometry", "clearance", "list_worlds", "load_world", "query"]
