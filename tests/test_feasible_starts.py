"""Campaign starts inside the flown controller's feasible set X_N (``campaign.feasible_starts``,
issue 34's "random recoveries from inside X_N")."""

import numpy as np

from tiltrotor._config import from_table
from tiltrotor.campaign import Campaign, Plan
from tiltrotor.campaign.runner import FeasibleStarts, Prepared
from tiltrotor.campaign.store import store_columns
from tiltrotor.scenario.scenario import Scenario
from tiltrotor.sim.starts import starts_in_feasible_set


def _plan(tmp_path, feasible: bool) -> Plan:
    table = {
        "campaign": {
            "controllers": ["tube", "lqr"],
            "runs": 12,
            "seed": 3,
            "duration": 1.0,
            "feasible_starts": feasible,
        },
        "scenario": {"trajectory": {"type": "hover"}, "disturbance": []},
        # offsets up to 1.6 m: E is 1 m wide, so some draws start outside X_N
        "sample": [
            {"path": "scenario.initial.position.0", "low": -1.6, "high": 1.6},
            {"path": "scenario.initial.load_angles.0", "low": -0.4, "high": 0.4},
        ],
    }
    return Plan(from_table(Campaign, table), tmp_path)


def test_each_run_flies_its_first_draw_inside_the_feasible_set(tmp_path, design):
    plan = _plan(tmp_path, True)
    assert plan.config_table("tube", plan.values(0)) == design.config  # the session's design
    starts = FeasibleStarts(plan, Prepared({design.key: design}, {}, {}, []))
    draws = [starts.draw(i, "tube", design.key) for i in range(plan.n_runs)]
    ctl = starts.controllers[("tube", design.key)]
    for i, d in enumerate(draws):
        inside = [
            starts_in_feasible_set(
                from_table(Scenario, plan.scenario_table(i, plan.values(i, k))), ctl, design
            )
            for k in range(d + 1)
        ]
        assert inside == [False] * d + [True], i  # the first draw inside, none skipped
        task = plan.task(i, "tube", design.key, None, d)
        assert task.draws == d + 1 and task.values == plan.values(i, d)
    assert 0 in draws and max(draws) > 0  # some kept their own samples, some were drawn again
    assert all(starts.draw(i, "lqr", design.key) == 0 for i in range(3))  # no QP: the first
    # a later draw samples anew on run i's own seed for the wind and noise
    assert plan.values(0, 1) != plan.values(0, 0) and plan.task(0, "tube", "", None, 1).seed == (
        plan.run_seed(0)
    )
    assert "draws" in store_columns(plan, [])


def test_without_the_option_the_flights_are_as_they_were(tmp_path):
    plan = _plan(tmp_path, False)
    task = plan.task(5, "tube", "", None)
    assert task.draws == 0 and task.values == plan.values(5)
    seq = np.random.default_rng(np.random.SeedSequence(3, spawn_key=(5,)))
    assert task.values["scenario.initial.position.0"] == seq.uniform(-1.6, 1.6)
    assert "draws" not in store_columns(plan, [])
