"""A track lost to the formation's own motion is re-acquired where the shape puts it now.

The robot sees neighbours 2 and 3 at their guesses; the formation then turns 90 degrees and grows
by 1.2 about this robot (slowly enough to track) while neighbour 3 is hidden. Robot 5, not a
neighbour, stands near where 3 was last seen. When 3 shows again, where the shape says (its guess
turned and scaled as neighbour 2's track was), it is taken; with the old anchors only (its last
position and its guess) the search takes robot 5 instead.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.agents.tracker import Perception
from tests.agents import synthetic as S

GUESS = np.array([(1.0, 0.0), (0.0, 1.0)])
STRANGER = np.array([0.7, 1.4])  # robot 5: 0.8 m from 3's last position, 0.44 m off 2's path at most


def similarity(angle: float, scale: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return scale * np.array([[c, -s], [s, c]])


def run(p: Perception) -> np.ndarray:
    t, dt, steps = 0.0, 0.2, 60
    p.update(S.scan(S.cast([(c, S.RADIUS) for c in GUESS], [])), received_at=t)
    for k in range(1, steps + 1):  # 1.5 deg and 1/300 of scale a scan; 3 hidden, robot 5 in view
        A = similarity(math.radians(90.0) * k / steps, 1.0 + 0.2 * k / steps)
        t += dt
        p.predict(np.zeros(2), dt)
        p.update(S.scan(S.cast([(A @ GUESS[0], S.RADIUS), (STRANGER, S.RADIUS)], [])), received_at=t)
    A = similarity(math.radians(90.0), 1.2)
    truth = GUESS @ A.T
    for _ in range(3):  # 3 shows again where the shape puts it
        t += dt
        p.predict(np.zeros(2), dt)
        p.update(S.scan(S.cast([(truth[0], S.RADIUS), (truth[1], S.RADIUS), (STRANGER, S.RADIUS)], [])), t)
    obs = p.observe(t)
    assert obs.tracked.all()
    np.testing.assert_allclose(obs.position[0], truth[0], atol=5e-3)
    return obs.position[1]


def perception() -> Perception:
    return Perception(S.config(neighbors=(2, 3), guess=[tuple(g) for g in GUESS], lost_timeout_s=1.0))


def test_a_lost_neighbour_is_found_where_the_shape_puts_it_not_on_a_stranger():
    found = run(perception())
    np.testing.assert_allclose(found, similarity(math.radians(90.0), 1.2) @ GUESS[1], atol=5e-3)


def test_the_old_anchors_alone_take_the_stranger(monkeypatch):
    """The control: without the shape's anchor the same run puts neighbour 3 on robot 5."""
    monkeypatch.setattr(Perception, "_expected_from_shape", lambda self, known: None)
    found = run(perception())
    assert found == pytest.approx(STRANGER, abs=5e-3)
