"""Camera-follow (console.camera) without a browser: a following tab's camera moves with the body, by exactly
the body's motion; a tab with Follow off, or whose browser has not reported its camera yet, is left alone."""

from types import SimpleNamespace

import numpy as np

from console.camera import CameraFollow


class _Camera:
    def __init__(self, position=None):
        self._position = None if position is None else np.asarray(position, dtype=float)

    @property
    def position(self):
        assert self._position is not None  # as viser's camera handle before the browser reports it
        return self._position

    @position.setter
    def position(self, value):
        self._position = np.asarray(value, dtype=float)


def _panel(follow, camera):
    return SimpleNamespace(follow=follow, client=SimpleNamespace(camera=camera))


def test_camera_follow_shifts_by_the_body_motion_and_skips_tabs_that_do_not_follow() -> None:
    on, off, unknown = _Camera([1.0, 2.0, 3.0]), _Camera([5.0, 5.0, 5.0]), _Camera()
    panels = {1: _panel(True, on), 2: _panel(False, off), 3: _panel(True, unknown)}
    follow = CameraFollow()
    follow.update(panels, [0.0, 0.0, 0.82])  # the first pose only anchors
    np.testing.assert_allclose(on.position, [1.0, 2.0, 3.0])
    follow.update(panels, [0.3, -0.1, 0.80])
    np.testing.assert_allclose(on.position, [1.3, 1.9, 2.98])
    np.testing.assert_allclose(off.position, [5.0, 5.0, 5.0])
    assert unknown._position is None
    panels[1].follow = False  # switched off, then on again: anchors afresh, no jump by the motion meanwhile
    follow.update(panels, [1.0, 0.0, 0.80])
    panels[1].follow = True
    follow.update(panels, [1.0, 0.0, 0.80])
    follow.update(panels, [1.1, 0.0, 0.80])
    np.testing.assert_allclose(on.position, [1.4, 1.9, 2.98])
