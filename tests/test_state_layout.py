"""The named layouts of tiltrotor.model.layout: they partition their vectors, agree with the
coordinate names, and the symbolic model puts each physical effect where the names say."""

import casadi as ca
import numpy as np
import pytest

from tiltrotor.model import layout
from tiltrotor.model.dynamics import pack_parameters, symbolic_model


def _covered(parts, n):
    """The indices the parts (ints or slices) cover, in order."""
    out = []
    for p in parts:
        out += list(range(n))[p] if isinstance(p, slice) else [p]
    return out


def test_the_coordinate_indices_name_q():
    expect = ["x", "y", "z", "phi", "theta", "psi", "alpha_R", "alpha_L", "gamma_1", "gamma_2"]
    assert list(layout.Q_NAMES) == expect
    assert [getattr(layout, name.upper()) for name in layout.Q_NAMES] == list(range(layout.NQ))
    assert len(layout.Q_UNITS) == layout.NQ and layout.NX == 2 * layout.NQ
    assert layout.U_NAMES[layout.THRUST] == ("f_R", "f_L")
    assert layout.U_NAMES[layout.TILT_TORQUE] == ("tau_alpha_R", "tau_alpha_L")
    assert layout.D_NAMES[layout.D_VEHICLE] == ("d_x", "d_y", "d_z")
    assert layout.D_NAMES[layout.D_LOAD] == ("dl_x", "dl_y", "dl_z")


def test_the_model_package_names_are_the_layouts():
    import tiltrotor.model as model
    from tiltrotor.model import dynamics

    for name in ("NQ", "NX", "NU", "Q_NAMES", "Q_UNITS", "U_NAMES", "U_UNITS", "D_NAMES"):
        assert getattr(model, name) is getattr(layout, name) is getattr(dynamics, name)


def test_the_slices_partition_the_state_in_order():
    q_parts = (layout.POSITION, layout.ATTITUDE, layout.TILT, layout.LOAD)
    rates = (layout.VELOCITY, layout.ATTITUDE_RATE, layout.TILT_RATE, layout.LOAD_RATE)
    assert _covered(q_parts + rates, layout.NX) == list(range(layout.NX))
    assert _covered((layout.Q_SLICE, layout.DQ_SLICE), layout.NX) == list(range(layout.NX))
    assert [layout.rate(p) for p in q_parts] == list(rates)
    assert layout.rate(layout.PSI) == layout.NQ + layout.PSI and layout.rate(
        (layout.X, layout.Z)
    ) == (layout.NQ, layout.NQ + layout.Z)
    names = dict(zip(("POSITION", "ATTITUDE", "TILT", "LOAD"), q_parts, strict=True))
    expect = {
        "POSITION": ("x", "y", "z"),
        "ATTITUDE": ("phi", "theta", "psi"),
        "TILT": ("alpha_R", "alpha_L"),
        "LOAD": ("gamma_1", "gamma_2"),
    }
    assert {k: layout.Q_NAMES[v] for k, v in names.items()} == expect
    assert layout.Q_NAMES[layout.PLANAR] == ("x", "y") and layout.Q_NAMES[layout.ROLL_PITCH] == (
        "phi",
        "theta",
    )
    assert layout.Q_NAMES[layout.POSE] == ("x", "y", "z", "phi", "theta", "psi")


def test_the_inner_and_outer_coordinates():
    from tiltrotor.control.inner_model import OUTPUT_NAMES, Q1

    assert Q1 == layout.Q1 and [layout.Q_NAMES[i] for i in layout.Q1] == list(
        layout.Q_NAMES[layout.INNER_Q]
    )
    assert [layout.Q_NAMES[i] for i in layout.Q1] == [
        "z",
        "phi",
        "theta",
        "psi",
        "alpha_R",
        "alpha_L",
    ]
    assert [layout.Q_NAMES[i] for i in layout.Q2] == ["x", "y", "gamma_1", "gamma_2"]
    assert sorted(layout.Q1 + layout.Q2) == list(range(layout.NQ))
    assert OUTPUT_NAMES == layout.Q_NAMES[layout.INNER_OUTPUTS] == ("z", "phi", "theta", "psi")
    assert layout.N_XBAR == 2 * len(layout.Q1) + 4


def test_the_reference_rows_name_coordinates_of_q():
    rows = (layout.REF_X, layout.REF_Y, layout.REF_Z, layout.REF_PSI)
    assert list(rows) == list(range(layout.REF_ROWS))
    assert (
        tuple(layout.Q_NAMES[i] for i in layout.REF_IN_Q)
        == layout.REF_ROW_NAMES
        == ("x", "y", "z", "psi")
    )
    assert layout.REF_SHAPE == (4, 5) and layout.REF_SIZE == 20
    assert _covered((layout.REF_PLANAR, layout.REF_INNER), layout.REF_ROWS) == list(
        range(layout.REF_ROWS)
    )
    # the planar reference is rows x, y and columns 0..2 of the reference, row-major
    ref = np.arange(layout.REF_SIZE, dtype=float).reshape(layout.REF_SHAPE)
    planar = np.ravel(ref[layout.REF_PLANAR, : layout.PLANAR_ORDERS])
    assert planar.size == layout.PLANAR_SIZE
    for k in range(layout.PLANAR_ORDERS):
        assert list(planar[layout.planar_entries(k)]) == [
            ref[layout.REF_X, k],
            ref[layout.REF_Y, k],
        ]
    # the inner loop's reference: the outputs' rows, the shaper's rows among them
    assert (layout.OUT_Z, layout.OUT_PHI, layout.OUT_THETA, layout.OUT_PSI) == (0, 1, 2, 3)
    assert _covered((layout.OUT_Z, layout.OUT_ATTITUDE), layout.REF_ROWS) == list(
        range(layout.REF_ROWS)
    )
    assert _covered((layout.OUT_ROLL_PITCH,), layout.REF_ROWS) == [layout.OUT_PHI, layout.OUT_THETA]


def test_the_run_logs_reference_columns_are_those_of_q():
    from tiltrotor.sim.results import AXES

    assert AXES["reference"][0] == list(layout.Q_NAMES[layout.POSE])
    assert AXES["reference"][1] == list(layout.Q_UNITS[layout.POSE])
    assert AXES["state"][0][: layout.NQ] == list(layout.Q_NAMES)


def test_the_controller_states_are_partitioned():
    from tiltrotor.sim.results import AXES

    assert _covered(
        (layout.S_THRUST, layout.S_THRUST_RATE, layout.S_INTEGRAL, layout.S_INPUT), layout.NS
    ) == list(range(layout.NS))
    errors = (
        layout.E_POSITION,
        layout.E_LOAD,
        layout.E_VELOCITY,
        layout.E_LOAD_RATE,
        layout.E_INTEGRAL,
    )
    assert _covered(errors, layout.N_ERROR) == list(range(layout.N_ERROR))
    assert _covered((layout.E_Q2, layout.E_DQ2, layout.E_INTEGRAL), layout.N_ERROR) == list(
        range(layout.N_ERROR)
    )
    names = AXES["error_state"][0]
    assert names[layout.E_LOAD] == ["e_gamma_1", "e_gamma_2"]
    assert names[layout.E_VELOCITY] == ["e_dx", "e_dy"] and names[layout.E_INTEGRAL] == [
        "int_e_x",
        "int_e_y",
    ]
    memory = (
        layout.MEM_INTEGRAL,
        layout.MEM_UPSILON,
        layout.MEM_HAS_UPSILON,
        layout.MEM_DELTA_UPSILON,
    )
    memory += (layout.MEM_PREDICTION, layout.MEM_DHAT, layout.MEM_NOMINAL, layout.MEM_HISTORY)
    assert _covered(memory, layout.MEMORY_SIZE) == list(range(layout.MEMORY_SIZE))


def test_the_outer_memory_vector_follows_the_layout():
    from tiltrotor.control.outer import OuterMemory

    m = OuterMemory(
        integral=np.array([1.0, 2.0]),
        ups=np.array([3.0, 4.0]),
        delta_ups=np.array([5.0, 6.0]),
        prediction=np.arange(10.0) + 10.0,
        dhat=np.array([7.0, 8.0]),
    )
    v = m.vector()
    assert v.shape == (layout.MEMORY_SIZE,)
    assert list(v[layout.MEM_INTEGRAL]) == [1, 2] and list(v[layout.MEM_UPSILON]) == [3, 4]
    assert v[layout.MEM_HAS_UPSILON] == 1.0 and list(v[layout.MEM_DELTA_UPSILON]) == [5, 6]
    assert list(v[layout.MEM_PREDICTION]) == list(m.prediction) and list(v[layout.MEM_DHAT]) == [
        7,
        8,
    ]
    assert OuterMemory().vector()[layout.MEM_HAS_UPSILON] == 0.0  # no command in flight yet


@pytest.fixture(scope="module")
def model_at_a_state(plant):
    """B, B_d, mu and the gradient of the potential energy of the symbolic model at a
    generic state of the paper's vehicle."""
    m = symbolic_model()
    f = ca.Function("f", [m.q, m.dq, m.p], [m.B, m.Bd, m.mu, m.G])
    q = np.linspace(0.1, 0.5, layout.NQ)
    out = f(q, np.zeros(layout.NQ), pack_parameters(plant.params))
    return [np.array(a) for a in out]


def test_the_symbolic_model_puts_each_effect_where_the_layout_says(model_at_a_state, plant):
    B, Bd, mu, G = model_at_a_state
    # the servo torques drive the tilt coordinates alone, one each
    assert np.array_equal(B[:, layout.TILT_TORQUE], np.eye(layout.NQ)[:, layout.TILT])
    # the thrusts act on the position and attitude, never directly on the tilts or the load
    assert (
        np.abs(B[layout.TILT, layout.THRUST]).max() == 0
        and np.abs(B[layout.LOAD, layout.THRUST]).max() == 0
    )
    assert np.abs(B[layout.POSITION, layout.THRUST]).max() > 0
    # the force on the vehicle enters the position rows as is
    assert np.array_equal(Bd[:, layout.D_VEHICLE], np.eye(layout.NQ)[:, layout.POSITION])
    # the rope's friction acts on the load angles alone
    assert np.flatnonzero(np.diag(mu)).tolist() == list(range(layout.NQ))[layout.LOAD]
    # gravity: no force along x, y or the yaw, the whole weight along z
    assert np.abs(G[[layout.X, layout.Y, layout.PSI]]).max() < 1e-12
    assert G[layout.Z, 0] == pytest.approx(plant.params.total_mass * abs(plant.params.g_z))
