"""The operator console (viser, in a browser): talks to the backend only over
Zenoh, holds no physics and never imports MuJoCo. Built in a later issue."""
