"""One robot's sigma basis computed alone is that robot's row of the fleet's bases, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.core.motion import motion_basis, robot_motion_basis
from phalanx.core.shapes import named_shape


@pytest.mark.parametrize(("name", "n"), [("square", None), ("lattice", 16), ("polygon", 7), ("lattice", 40)])
def test_one_robots_basis_is_its_row_of_the_fleets(name, n):
    shape = named_shape(name, n)
    fleet = motion_basis(shape.edges, shape.positions)
    for i in range(len(shape.positions)):
        alone = robot_motion_basis(shape.edges, shape.positions, i)
        assert alone.shape == fleet.per_robot[i].shape
        assert np.array_equal(alone, fleet.per_robot[i]), i
