"""Plan measures against hand-made plans and NumPy loops."""

import numpy as np

from mastl_cli.dsl import parse_spec
from mastl_cli.planning.measures import OUTSIDE_MARGIN, plan_measures

SPEC = """
region A = box(center=(1, 1), size=1.0)
region B = box(center=(3, 3), size=1.0)
plan length = 4, interval = 10
spec = eventually[0, 2] in(A) and eventually[2, 4] in(B)
"""


def test_measures_of_hand_made_plans():
    spec = parse_spec(SPEC)
    good = [[1, 1], [1, 1], [3, 3], [3, 3], [3, 3]]  # in A early, in B late: 0.5 inside each
    late = [[0, 0], [0, 0], [0, 0], [3, 3], [3, 3]]  # never in A
    away = [[1, 1], [-1, 1], [3, 3], [5.0, 3], [3, 3]]  # satisfied, but leaves the area twice
    measures = plan_measures(spec, np.asarray([[good, late], [away, good]], float), 4.0)
    np.testing.assert_allclose(measures.robustness, [[0.5, -0.5], [0.5, 0.5]], atol=1e-6)
    np.testing.assert_allclose(measures.satisfied_rate, [0.5, 1.0])
    for episode, plans in enumerate([[good, late], [away, good]]):
        for agent, plan in enumerate(plans):
            steps = [np.hypot(*np.subtract(b, a)) for a, b in zip(plan, plan[1:])]
            assert np.isclose(measures.length_m[episode, agent], sum(steps))
        outside = sum(not all(-OUTSIDE_MARGIN <= c <= 4 + OUTSIDE_MARGIN for c in point)
                      for plan in plans for point in plan)
        assert np.isclose(measures.outside_rate[episode], outside / 10)
    assert measures.outside_rate[1] == 0.2
