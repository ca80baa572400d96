import os
import sys

# The references live beside the tests; YOLO must never reach the network in tests.
sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import tempfile

# With CI set, a skip fails the run unless the test is marked needs_hardware (ci_skips.py).
pytest_plugins = ["ci_skips"]

# ultralytics writes its settings here; a fresh folder keeps tests off the user's settings.
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="eal-yolo-"))
