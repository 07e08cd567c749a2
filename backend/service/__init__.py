"""The backend process: the real-time loop that runs the controller on the simulated robot (``backend``),
its command intake, lease and access control, and what it publishes."""
