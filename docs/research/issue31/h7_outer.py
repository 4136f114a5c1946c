"""h7: the outer tube MPC on the model with the realised attitude response
(tiltrotor.control.attitude_response), designed, flown on the paper vehicle to the operating
points, and linearised there (outer Jacobians for the hardware loop: outer_TAG.npz, read by
eval_outer.py TAG dur,box).

usage: h7_outer.py TAG [--taps=shaper|a,b,c,...] [--hw=1e-3] [--R=1] [--points=0,7]
       [key=value ...]   (controller config overrides as outer_variant.py: inner.shaper_duration=0.12)
--taps: the model's share of a command per outer period (default: the shaper's, exact), one
  list for both channels or 'x-list/y-list' (Upsilon_1 / Upsilon_2);
--hw: Q weight of each past command relative to R; --R: factor on R; --fly=SECONDS: fly the
paper scenario (0: whole) with the shipped outer loop and the variant first (points only if given)."""
import dataclasses, json, math, sys, time
import numpy as np
from tiltrotor.analysis import margins as mg
from tiltrotor.control.attitude_response import (AttitudeResponseOuterLoop, ResponseMemory,
                                                  design_response_outer, shaper_taps)
from tiltrotor.control.cascade import CascadeController, inner_reference
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import layout, load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import IncompleteRun, run_closed_loop

tag = sys.argv[1]
opts = dict(a[2:].split("=", 1) for a in sys.argv[2:] if a.startswith("--"))
cfg = load_controller_config()
for a in sys.argv[2:]:
    if a.startswith("--"):
        continue
    k, v = a.split("=")
    sect, field = k.split(".")
    val = json.loads(v)
    sub = getattr(cfg, sect)
    if isinstance(getattr(sub, field), tuple):
        val = tuple(val)
    cfg = dataclasses.replace(cfg, **{sect: dataclasses.replace(sub, **{field: val})})
params = load_parameters(); base = load_scenario()
design, _ = get_design(params, cfg)
inn = cfg.inner
ratio = cfg.inner_steps_per_outer
taps = (shaper_taps(inn.shaper_duration, inn.shaper_box, inn.Ts, ratio)
        if opts.get("taps", "shaper") == "shaper" else np.array([[float(t) for t in ch.split(",")] for ch in opts["taps"].split("/")]).T.squeeze())
t0 = time.time()
rd = design_response_outer(design.outer, taps, float(opts.get("hw", 1e-3)), float(opts.get("R", 1.0)))
print(f"{tag}: taps {np.round(rd.taps, 4).tolist()} N={rd.A.shape[1]} design {time.time()-t0:.1f}s "
      f"terminal {rd.omega.polytope.A.shape[0]} rows certified {rd.omega.certified} "
      f"LMI ok {rd.lyapunov.certificate_ok}", flush=True)
pts = mg.operating_points()
sel = [int(p) for p in opts["points"].split(",")] if "points" in opts else [0, 7, 9, 11, 14, 17]


def make_ctrl():
    return CascadeController(params, design, cfg, outer=AttitudeResponseOuterLoop(params, design, rd))


def linearize(point):
    To = cfg.outer.Ts
    duration = math.ceil(mg.SETTLE_SECONDS / To) * To
    sc = mg._scenario(base, duration, point.force)
    if point.plant:
        sc = dataclasses.replace(sc, plant=dict(point.plant))
    ref = mg._Cruise(point.velocity, point.yaw, duration)
    lost = ""
    for _ in range(4):
        ctrl = make_ctrl()
        try:
            res = run_closed_loop(sc, cfg, params, reference=ref, controller=ctrl, design=design, loop="python")
            break
        except IncompleteRun as exc:
            lost = str(exc)
            t_lost = float(exc.results.arrays["t"][-1])
            duration = max(To, math.floor(0.6 * t_lost / To) * To)
            sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, duration=duration))
    a = res.arrays
    x = a["x"][-1].copy(); t_end = float(a["t"][-1])
    u_applied = ctrl.inner.u
    plant_params = params.scaled(dict(point.plant)) if point.plant else params
    d6 = np.concatenate([sum((d.force(t_end) for d in sc.disturbance), np.zeros(3)), np.zeros(3)])
    Ac, Bc = mg._plant_jacobians(plant_params, x, u_applied, d6)
    inner = ctrl.inner
    r_now = ref(t_end)
    z0 = np.concatenate([x, inner_reference(r_now, ctrl.shaped_attitude()).ravel(), inner.state])
    zc = np.cumsum([layout.NX, layout.REF_SIZE])
    J = mg._central(lambda z: np.concatenate(inner.step_map(*np.split(z, zc))), z0, layout.NU + layout.NS)
    ol = ctrl.outer
    planar = r_now[layout.REF_PLANAR, : layout.PLANAR_ORDERS]
    m0 = ol.memory
    nh = m0.history.shape[0]
    pieces = [x, u_applied, m0.integral, m0.history.ravel(), m0.delta_ups, m0.prediction, m0.dhat]
    y0 = np.concatenate(pieces)
    yc = np.cumsum([np.size(p) for p in pieces])[:-1]

    def outer_fun(y):
        xy, uy, it, hi, du, pr, dh = np.split(y, yc)
        mem = ResponseMemory(it, hi.reshape(nh, 2), du, pr, dh, True)
        att, m, _ = ol.step_from(mem, xy, planar, uy)
        return np.concatenate([att, m.integral, m.history.ravel(), m.delta_ups, m.prediction, m.dhat])

    O = mg._central(outer_fun, y0, 2 + y0.size - yc[1])
    lin = mg.LinearCascade(Ac=Ac, Bc=Bc, Jx=J[:, : zc[0]], Jr=J[:, zc[0]: zc[1]], Js=J[:, zc[1]:],
                           Ox=O[:, : yc[0]], Ou=O[:, yc[0]: yc[1]], Oo=O[:, yc[1]:],
                           H=mg._shaper_fir(cfg), Ts=cfg.inner.Ts, ratio=ratio)
    err = float(np.linalg.norm(x[layout.POSITION] - r_now[layout.REF_POSITION, 0]))
    return lin, lost, err, res


if "fly" in opts:  # the paper scenario, the shipped cascade and the variant in this process
    sc = base if float(opts["fly"]) <= 0 else base.shortened(float(opts["fly"]))
    for label, ctrl in (("shipped", None), (tag, make_ctrl())):
        try:
            r = run_closed_loop(sc, cfg, params, controller=ctrl, design=design, loop="python")
            m = r.meta["metrics"]
            print(f"paper scenario ({sc.simulation.duration:g} s) {label}: completed, " + ", ".join(
                f"{k} {m[k]:.4f}" for k in ("rms_xy", "rms_z", "max_gamma_dev") if k in m), flush=True)
        except IncompleteRun as exc:
            print(f"paper scenario {label}: LOST {str(exc)[:120]}", flush=True)
    sel = [int(p) for p in opts["points"].split(",")] if "points" in opts else []
out = {}
for i in sel:
    p = pts[i]
    t1 = time.time()
    lin, lost, err, res = linearize(p)
    rho = lin.spectral_radius()
    dm = lin.delay_margin() if rho < 1 else 0.0
    out[f"{i}_Ox"], out[f"{i}_Ou"], out[f"{i}_Oo"], out[f"{i}_H"] = lin.Ox, lin.Ou, lin.Oo, lin.H
    out[f"{i}_rho_paper"] = rho
    print(f"{tag} {i} {p.name}: paper vehicle rho {rho:.4f} delay {dm*1e3:.1f} ms pos err {err:.2e} "
          f"lost '{lost[:60]}' ({time.time()-t1:.0f}s)", flush=True)
    np.savez(f"./outer_{tag}.npz", **out)
