"""A flight rendered by MuJoCo's offscreen renderer (``tiltrotor animate --renderer mujoco``).

The logged states are replayed on the vehicle's MJCF (:mod:`tiltrotor.model.mjcf`): only the
kinematics, nothing is simulated. Offscreen rendering needs an OpenGL context without a display:
``MUJOCO_GL=egl`` (a GPU or Mesa's EGL) or ``osmesa``; :func:`mujoco_renderer_problem` says in one
line why there is none, and the command then keeps the matplotlib animation.

MuJoCo binds its GL backend when it is first imported, and a backend without a display aborts
the process instead of raising: the probe and the rendering therefore run in a child process
(``python -m tiltrotor.plots.mujoco_video``) with ``MUJOCO_GL`` defaulting to ``egl``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..model.layout import POSITION, Q_SLICE, Z
from ..model.mjcf import QPOS_FROM_Q, mjcf_string
from ..model.params import PlantParameters
from ..sim.results import Results, drawable

__all__ = ["mujoco_renderer_problem", "mujoco_animate"]

_PROBE_SIZE = 16  # pixels of the probe frame


def _mujoco():
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco picks its GL backend
    import mujoco

    return mujoco


_PROBE = """
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
with mujoco.Renderer(m, {n}, {n}) as r:
    r.update_scene(d)
    r.render()
"""


def _child_env() -> dict:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    return env


def mujoco_renderer_problem() -> str | None:
    """None when an offscreen MuJoCo frame can be rendered here, else why not (one line)."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return "the mujoco package is not installed (pip install 'tiltrotor[mujoco]')"
    env = _child_env()
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE.format(n=_PROBE_SIZE)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    if proc.returncode == 0:
        return None
    lines = [ln.strip() for ln in proc.stderr.splitlines() if ln.strip()]
    why = lines[-1] if lines else f"exit code {proc.returncode}"
    return f"MUJOCO_GL={env['MUJOCO_GL']}: {why}"


def mujoco_animate(results, out: str | Path, fps: float = 30.0, speed: float = 1.0) -> dict:
    """Render ``results`` (a Results or a results file) to ``out`` (.mp4 or .gif) with MuJoCo,
    in a child process (module docstring). Returns the path, frames and fps.

    Raises
    ------
    RuntimeError
        If the child fails (its last line of error output).
    """
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--out: {out.name}: expected a .mp4 or .gif file")
    with tempfile.TemporaryDirectory() as tmp:
        # drawn up to its last finite sample (said here: the child's warnings are not shown)
        path = drawable(results).save(Path(tmp) / "results.nc")
        cmd = [sys.executable, "-m", __name__, str(path), str(out), repr(fps), repr(speed)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_child_env())
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        raise RuntimeError(f"MuJoCo rendering failed: {lines[-1] if lines else proc.returncode}")
    frames = int(proc.stdout.split()[-1])
    return {"path": out, "frames": frames, "fps": fps}


def _render(results, out: str | Path, fps: float, speed: float, size=(960, 720)) -> int:
    """Frame k shows the logged sample nearest to ``t_0 + k speed / fps``, as the matplotlib
    animation does; a free camera follows the vehicle. Returns the number of frames."""
    import imageio_ffmpeg

    mujoco = _mujoco()
    res = Results.load(results)
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--out: {out.name}: expected a .mp4 or .gif file")
    out.parent.mkdir(parents=True, exist_ok=True)
    params = PlantParameters.from_dict(res.meta["plant_parameters"])
    model = mujoco.MjModel.from_xml_string(mjcf_string(params))
    data = mujoco.MjData(model)
    t, x = res["t"], res["x"]
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    model.geom_pos[floor, 2] = float(x[:, Z].min()) - params.rope_length - 0.5
    n_frames = max(1, int(round((t[-1] - t[0]) * fps / speed)))
    samples = np.searchsorted(t, t[0] + np.arange(n_frames) * speed / fps).clip(0, t.size - 1)
    samples[-1] = t.size - 1
    w, h = size
    model.vis.global_.offwidth, model.vis.global_.offheight = max(w, 640), max(h, 480)
    cam = mujoco.MjvCamera()
    cam.distance, cam.elevation, cam.azimuth = 3.0, -20.0, 135.0
    kw = (
        {"codec": "gif", "pix_fmt_out": "pal8"}
        if out.suffix.lower() == ".gif"
        else {"codec": "libx264", "pix_fmt_out": "yuv420p", "quality": 7}
    )
    tmp = out.with_name(f".{out.name}.partial{out.suffix}")
    writer = imageio_ffmpeg.write_frames(
        str(tmp), (w, h), fps=fps, pix_fmt_in="rgb24", macro_block_size=1, **kw
    )
    writer.send(None)
    try:
        with mujoco.Renderer(model, h, w) as renderer:
            for k in samples:
                data.qpos[:] = x[k, Q_SLICE][QPOS_FROM_Q]
                mujoco.mj_kinematics(model, data)
                cam.lookat[:] = x[k, POSITION]
                renderer.update_scene(data, cam)
                writer.send(np.ascontiguousarray(renderer.render()).tobytes())
        writer.close()
        tmp.replace(out)
    finally:
        writer.close()
        tmp.unlink(missing_ok=True)
    return int(n_frames)


if __name__ == "__main__":  # the child process of mujoco_animate
    print(_render(sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])))
