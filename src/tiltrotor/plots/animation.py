"""A 3-D animation of a flight from its results file (never simulates).

It draws the body (the arm between the two thruster groups through the main body's CoM), the two
rotor groups as disks normal to their actual thrust directions (so the tilt angles show), the
thrust as arrows scaled by f_R and f_L, the rope and the load, the reference path, the trails of
vehicle and load, the disturbance force on the vehicle as an arrow, and a clock with the live
tracking errors. Every point comes from :meth:`tiltrotor.model.plant.Plant.geometry`, the model's
kinematics, evaluated on the logged states. Frames are encoded by the ffmpeg binary that ships
with ``imageio-ffmpeg`` (MP4/H.264, or GIF with a generated palette).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model.layout import LOAD, POSITION, PSI  # noqa: E402
from ..model.params import PlantParameters  # noqa: E402
from ..model.plant import Plant  # noqa: E402
from ..sim.results import drawable  # noqa: E402

__all__ = ["FlightAnimation", "animate"]

#: Trail length [s] of vehicle and load.
TRAIL_SECONDS = 6.0
#: Half-width of the chase camera's box [m].
FOLLOW_HALF_WIDTH = 1.6
#: Highest frame rate [1/s] (players and GIF timing go no further).
MAX_FPS = 240.0
#: Most frames of one video (an hour of flight at 30 fps is 108 000): a typo such as
#: ``--fps 1e9`` or ``--speed 1e-9`` is refused instead of rendering for days.
MAX_FRAMES = 500_000


class FlightAnimation:
    """The figure and its per-frame update.

    Parameters
    ----------
    results : Results or path
    fps : float
        Frames per second of the video.
    speed : float
        Flight seconds per video second (2: twice as fast).
    follow : bool
        A chase camera: centred on the vehicle, looking along its heading.
    size : (int, int)
        Frame size in pixels (even numbers).

    Attributes
    ----------
    n_frames : int
        ``round(duration * fps / speed)``; frame k shows the logged sample nearest to
        ``t_0 + k speed / fps``, the last frame the last sample.
    """

    def __init__(self, results, fps=30.0, speed=1.0, follow=False, size=(960, 720), dpi=100):
        if not (fps > 0 and math.isfinite(fps)):
            raise ValueError(f"--fps: must be a positive number, got {fps}")
        if fps > MAX_FPS:
            raise ValueError(f"--fps: at most {MAX_FPS:g} frames per second, got {fps:g}")
        if not (speed > 0 and math.isfinite(speed)):
            raise ValueError(f"--speed: must be a positive number, got {speed}")
        res = drawable(results)
        a, m = res.arrays, res.meta
        frames = float(a["t"][-1] - a["t"][0]) * fps / speed
        if frames > MAX_FRAMES:
            raise ValueError(
                f"--speed: {frames:.3g} frames at --fps {fps:g} and --speed {speed:g} (at most "
                f"{MAX_FRAMES}); raise --speed or lower --fps"
            )
        self.t, self.x, self.u = a["t"], a["x"], a["u"]
        self.d, self.ref = a["d"], a["ref"]
        self.fps, self.speed, self.follow = float(fps), float(speed), bool(follow)
        plant = Plant(PlantParameters.from_dict(m["plant_parameters"]))
        self.geo = plant.geometry(self.x)
        self.gamma_eq = np.array(m["gamma_eq"])
        self.hover_thrust = 0.5 * (m["trim"]["f_R"] + m["trim"]["f_L"])  # [N] per group
        self.weight = plant.params.total_mass * plant.params.g_z
        self.dt = float(self.t[1] - self.t[0]) if self.t.size > 1 else 1.0
        duration = float(self.t[-1] - self.t[0])
        self.n_frames = max(1, int(round(duration * self.fps / self.speed)))
        # sizes from the vehicle itself: the arm's half-span sets the disks and arrows
        span = float(np.linalg.norm(self.geo["rotor_right"][0] - self.geo["rotor_left"][0]))
        self.arrow = 0.6 * span  # length of the thrust arrow at hover thrust [m]
        self.disk = 0.35 * span
        self._build(size, dpi, m)

    def sample(self, k: int) -> int:
        """Index of the logged sample frame k shows (the last frame shows the end of the log:
        the end of the flight, or the moment it was stopped)."""
        if k >= self.n_frames - 1:
            return self.t.size - 1
        tk = k * self.speed / self.fps
        return int(min(max(round(tk / self.dt), 0), self.t.size - 1))

    def _build(self, size, dpi, meta):
        w, h = size
        self.fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        ax = self.fig.add_subplot(111, projection="3d")
        self.ax = ax
        pos = self.x[:, POSITION]
        load = self.geo["load"]
        ref = self.ref[:, POSITION]
        finite_ref = ref[np.isfinite(ref).all(axis=1)]
        ax.plot(*finite_ref.T, "k--", lw=0.8, alpha=0.6, label="reference")
        # its ends as markers: a hover reference is a single point, invisible as a line
        if len(finite_ref):
            ax.plot(*finite_ref[[0, -1]].T, "k+", ms=8, alpha=0.6)
        allp = np.vstack([pos, load, finite_ref])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        (self.trail,) = ax.plot([], [], [], "C0", lw=1.2, label="vehicle")
        (self.load_trail,) = ax.plot([], [], [], "C1", lw=0.8, label="load")
        (self.arm,) = ax.plot([], [], [], "k", lw=2.5)
        (self.rope,) = ax.plot([], [], [], "0.4", lw=1.0)
        (self.load_point,) = ax.plot([], [], [], "o", color="C1", ms=6)
        (self.disk_r,) = ax.plot([], [], [], "C3", lw=1.5)
        (self.disk_l,) = ax.plot([], [], [], "C2", lw=1.5)
        (self.thrust_r,) = ax.plot([], [], [], "C3", lw=1.0)
        (self.thrust_l,) = ax.plot([], [], [], "C2", lw=1.0)
        (self.force,) = ax.plot(
            [], [], [], "m", lw=2.0, label="disturbance (1 m per quarter weight)"
        )
        self.clock = self.fig.text(0.02, 0.95, "", family="monospace", fontsize=9, va="top")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.legend(loc="upper right", fontsize=7)
        title = meta.get("scenario", {}).get("trajectory", {}).get("type", "square")
        self.fig.suptitle(f"tiltrotor: {title} flight", fontsize=10)
        self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.93)
        if self.follow:
            self._limits(pos[0] - FOLLOW_HALF_WIDTH, pos[0] + FOLLOW_HALF_WIDTH)
            # the box moves with the vehicle: its tick labels would change every frame, and
            # their text is most of a full redraw (the clock gives the numbers)
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
                axis.set_ticklabels([])
        else:
            margin = 0.3  # [m] around everything drawn
            self._limits(lo - margin, np.maximum(hi + margin, lo - margin + 1.0))
        # The moving artists are drawn over a cached background (the view is fixed unless
        # following): one full draw, then only they are redrawn per frame.
        self._moving = [
            self.trail,
            self.load_trail,
            self.arm,
            self.rope,
            self.load_point,
            self.disk_r,
            self.disk_l,
            self.thrust_r,
            self.thrust_l,
            self.force,
        ]
        for artist in (*self._moving, self.clock):
            artist.set_animated(not self.follow)
        self._background = None

    def _limits(self, lo, hi):
        ax = self.ax
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(np.asarray(hi) - np.asarray(lo)))

    def _disk(self, centre, normal):
        n = normal / np.linalg.norm(normal)
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        s = np.linspace(0, 2 * np.pi, 25)
        return centre + self.disk * (np.outer(np.cos(s), a) + np.outer(np.sin(s), b))

    def draw(self, k: int) -> int:
        """Update the artists to frame k; returns the logged sample shown."""
        i = self.sample(k)
        g = {key: v[i] for key, v in self.geo.items()}
        j0 = max(0, i - int(TRAIL_SECONDS / self.dt))
        pos, load = self.x[j0 : i + 1, POSITION], self.geo["load"][j0 : i + 1]
        self.trail.set_data_3d(*pos.T)
        self.load_trail.set_data_3d(*load.T)
        arm = np.vstack([g["rotor_left"], g["body"], g["rotor_right"]])
        self.arm.set_data_3d(*arm.T)
        self.rope.set_data_3d(*np.vstack([g["origin"], g["load"]]).T)
        self.load_point.set_data_3d([g["load"][0]], [g["load"][1]], [g["load"][2]])
        self.disk_r.set_data_3d(*self._disk(g["rotor_right"], g["thrust_right"]).T)
        self.disk_l.set_data_3d(*self._disk(g["rotor_left"], g["thrust_left"]).T)
        for line, c, direction, f in (
            (self.thrust_r, g["rotor_right"], g["thrust_right"], self.u[i, 0]),
            (self.thrust_l, g["rotor_left"], g["thrust_left"], self.u[i, 1]),
        ):
            tip = c + direction * self.arrow * f / self.hover_thrust
            line.set_data_3d(*np.vstack([c, tip]).T)
        tip = g["origin"] + 4.0 * self.d[i] / self.weight  # 1 m per quarter of the weight
        self.force.set_data_3d(*np.vstack([g["origin"], tip]).T)
        e = self.x[i, POSITION] - self.ref[i, POSITION]
        gdev = np.abs(self.x[i, LOAD] - self.gamma_eq).max()
        self.clock.set_text(
            f"t = {self.t[i]:6.2f} s   |e_xy| = {math.hypot(e[0], e[1]):.3f} m   "
            f"|e_z| = {abs(e[2]):.3f} m   |gamma - gamma_eq| = {gdev:.3f} rad   "
            f"|d| = {np.linalg.norm(self.d[i]):.2f} N"
        )
        if self.follow:
            c = self.x[i, POSITION]
            self._limits(c - FOLLOW_HALF_WIDTH, c + FOLLOW_HALF_WIDTH)
            self.ax.view_init(elev=20.0, azim=math.degrees(self.x[i, PSI]) + 180.0)
        return i

    def frame(self, k: int) -> np.ndarray:
        """Frame k as an RGBA array (h, w, 4)."""
        canvas = self.fig.canvas
        self.draw(k)
        if self.follow:
            canvas.draw()
        else:
            if self._background is None:
                canvas.draw()  # everything but the animated artists
                self._background = canvas.copy_from_bbox(self.fig.bbox)
            canvas.restore_region(self._background)
            for artist in self._moving:
                self.ax.draw_artist(artist)
            self.fig.draw_artist(self.clock)
        return np.asarray(canvas.buffer_rgba())

    def close(self) -> None:
        plt.close(self.fig)


def animate(
    results,
    out: str | Path = "flight.mp4",
    fps: float = 30.0,
    speed: float = 1.0,
    follow: bool = False,
    progress: bool = True,
    size=(960, 720),
) -> dict:
    """Render the flight to ``out`` (``.mp4`` or ``.gif``); returns the frame count and path."""
    import imageio_ffmpeg

    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--out: {out.name}: expected a .mp4 or .gif file")
    out.parent.mkdir(parents=True, exist_ok=True)
    anim = FlightAnimation(results, fps, speed, follow, size)
    w, h = anim.fig.canvas.get_width_height()
    if out.suffix.lower() == ".gif":
        kw = {
            "codec": "gif",
            "pix_fmt_out": "pal8",
            "output_params": ["-filter_complex", "split[a][b];[a]palettegen[p];[b][p]paletteuse"],
        }
    else:
        kw = {"codec": "libx264", "pix_fmt_out": "yuv420p", "quality": 7}
    tmp = out.with_name(f".{out.name}.partial{out.suffix}")
    writer = imageio_ffmpeg.write_frames(
        str(tmp), (w, h), fps=anim.fps, pix_fmt_in="rgba", macro_block_size=1, **kw
    )
    writer.send(None)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=anim.n_frames, unit="frame", desc="animate", mininterval=0.5)
    try:
        for k in range(anim.n_frames):
            writer.send(np.ascontiguousarray(anim.frame(k)[:, :, :4]).tobytes())
            if bar is not None:
                bar.update(1)
        writer.close()
        tmp.replace(out)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
        anim.close()
        tmp.unlink(missing_ok=True)
    return {"path": out, "frames": anim.n_frames, "fps": anim.fps, "speed": anim.speed}
