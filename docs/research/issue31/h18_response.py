"""Issue 31 follow-up (h18): the outer model's response taps of a hardware controller, measured on
the package's own linearisation (tiltrotor.analysis.margins) rather than h7_response.py's research
copy, so that any inner period and bandwidths can be measured.

At hover, the cascade is linearised (the plant with its rotor states at the 50 ms lag, the inner
step, the shaper's FIR); the outer loop is left open. A unit attitude command (theta, then phi)
held for one outer period goes through the shaper's FIR, the inner loop and the plant; the output
is the inertial planar thrust force (R_B^I f^B)[x, y] linearised, divided by the vertical body
thrust (1 rad of command realised = 1). Its means over each outer period (trapezoid rule between
inner samples, as h7_response.py) are the taps [theta -> F_x, phi -> F_y] per period, as
measured (not normalised).

usage: h18_response.py 'JSON overrides' [n_taps]   (over params/hardware-controller.toml, as
h16_candidate.py; n_taps default 5). Prints the taps, their sums and the value at the outer
Nyquist frequency.
"""

import json
import sys

import casadi as ca
import numpy as np
from h16_candidate import candidate_file

from tiltrotor.analysis.lifted import zoh
from tiltrotor.analysis.margins import linearizations
from tiltrotor.analysis.steady_state import operating_points
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import layout, load_parameters
from tiltrotor.model.dynamics import pack_parameters, symbolic_model
from tiltrotor.scenario.scenario import load_scenario


def force_jacobians(params, q, f):
    """d F_xy / d q (2, 10) and d F_xy / d [f_R, f_L] (2, 2) at (q, f)."""
    m = symbolic_model()
    rr, rl = m.thrust_directions()
    F = (m.R @ (rr * m.u[0] + rl * m.u[1]))[0:2]
    F = ca.substitute(F, m.p, ca.DM(pack_parameters(params)))
    J = ca.Function("J", [m.q, m.u], [ca.jacobian(F, m.q), ca.jacobian(F, m.u)])
    u = np.array([f[0], f[1], 0.0, 0.0])
    Fq, Fu = (np.array(v) for v in J(q, u))
    return Fq, Fu[:, 0:2]


def response(lin, Fq, Ff, fz, ch, n_periods):
    """The realised planar force per inner step after a unit command on channel ``ch`` (0: phi,
    1: theta, the LinearCascade's order) held for one outer period; (n,) in rad of command."""
    Ad, Bd = zoh(lin.Ac, lin.Bc, lin.Ts)
    H, r, n = lin.H, lin.ratio, n_periods * lin.ratio + 1
    c = np.zeros(n)
    c[0:r] = 1.0
    X, s, out = np.zeros(lin.nx), np.zeros(lin.Js.shape[1]), []
    out_row = (layout.OUT_PHI, layout.OUT_THETA)[ch] * layout.REF_ORDERS
    for k in range(n):
        ref = np.zeros(layout.REF_SIZE)
        for i in range(min(k, H.shape[0])):  # the reference at step k: sum_i H_i c_{k-1-i}
            ref[out_row : out_row + layout.REF_ORDERS] += H[i] * c[k - 1 - i]
        o = lin.Jx @ X[: layout.NX] + lin.Jr @ ref + lin.Js @ s
        u, s = o[: layout.NU], o[layout.NU :]
        Fxy = Fq @ X[: layout.NQ] + Ff @ X[layout.NX : layout.NX + 2]  # rotor thrust states
        # theta -> +F_x, phi -> -F_y (a positive roll tilts the thrust to -y)
        out.append(Fxy[0] / fz if ch == 1 else -Fxy[1] / fz)
        X = Ad @ X + Bd @ u
    return np.array(out)


def period_means(y, ratio):
    yt = 0.5 * (y[:-1] + y[1:])
    n = yt.size // ratio
    return yt[: n * ratio].reshape(n, ratio).mean(1)


def main() -> None:
    overrides = json.loads(sys.argv[1])
    n_taps = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    params = load_parameters("hardware")
    config = load_controller_config(candidate_file("h18_response", overrides))
    design, _ = get_design(params, config)
    hover = next(p for p in operating_points() if p.name == "hover")
    lins, facts = linearizations(hover, load_scenario("paper"), config, params, design)
    lin = lins[facts["plant_cases"].index("rotor lag 50 ms")]
    # the force's Jacobians at the flight's end (linearizations flies the same flight)
    q, f = facts_point(hover, config, params, design)
    Fq, Ff = force_jacobians(params, q, f)
    fz = float(f[0] + f[1]) * np.cos(q[layout.ALPHA_R])
    taps = np.array(
        [
            period_means(response(lin, Fq, Ff, fz, ch, n_taps + 1), lin.ratio)[:n_taps]
            for ch in (1, 0)
        ]
    ).T
    nyq = (taps * (-1.0) ** np.arange(n_taps)[:, None]).sum(0)
    print(
        json.dumps(
            {
                "over": overrides,
                "Ts": config.inner.Ts,
                "ratio": lin.ratio,
                "response_taps": np.round(taps, 4).tolist(),
                "sums": np.round(taps.sum(0), 3).tolist(),
                "nyquist": np.round(nyq, 3).tolist(),
            }
        )
    )


def facts_point(point, config, params, design):
    """(q (10,), rotor thrusts (2,)) at the end of the flight to ``point``."""
    from tiltrotor.analysis.steady_state import settle

    fl = settle(point, load_scenario("paper"), config, params, design)
    a = fl.results.arrays
    return a["x"][-1][: layout.NQ].copy(), a["rotor_thrust"][-1].copy()


if __name__ == "__main__":
    main()
