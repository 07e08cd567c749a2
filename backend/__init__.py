"""The robot's backend: the simulated world (MuJoCo), the controller blocks and
the scenarios that drive them. Never imports viser."""
