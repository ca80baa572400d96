"""A robot's ROS bags as replay datasets (``eal import-bag``), read with the pure-Python
``rosbags`` library: ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 and MCAP storage), no ROS
install needed (``pip install '.[robot]'``).

One concept a module: :mod:`eal.bags.options` (what an import is asked and what it did),
:mod:`eal.bags.topics` (a bag's topics and messages), :mod:`eal.bags.messages` (ROS messages
decoded to numpy), :mod:`eal.bags.transforms` (poses over time and TF chains),
:mod:`eal.bags.trajectories` (poses onto the lattice, actions, trajectory cuts),
:mod:`eal.bags.importer` (:func:`import_bag`, the streamed import) and
:mod:`eal.bags.writer` (bags written from a simulator).
"""

from eal.bags.importer import import_bag
from eal.bags.options import BagImportError, BagImportOptions, BagImportSummary
from eal.bags.topics import bag_topics
from eal.bags.trajectories import infer_action

__all__ = ["BagImportError", "BagImportOptions", "BagImportSummary", "bag_topics",
           "import_bag", "infer_action"]
