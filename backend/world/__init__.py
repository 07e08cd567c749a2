"""The simulated world: the MuJoCo robot (``sim``), its terrain (bricks, stairs, a map's height field) and the
simulated LIDAR. Only this package knows MuJoCo; the controller sees it through ``backend.frames``."""
