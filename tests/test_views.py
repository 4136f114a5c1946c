"""The animation and the HTML report: frame counts, drawn geometry against an independent
kinematics, a self-contained page, and the page in a real headless browser (where one exists)."""

import math
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tiltrotor.plots.animation import FlightAnimation, animate
from tiltrotor.plots.report import departures, run_report
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
from tiltrotor.sim.results import Results

DURATION = 3.0


@pytest.fixture(scope="module")
def results_file(tmp_path_factory, design):
    res = run_closed_loop(load_scenario().shortened(DURATION), design=design)
    path = tmp_path_factory.mktemp("run") / "results.nc"
    res.save(path)
    return path


def _rot(a, axis):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _load_position(x, rope):
    """Independent oracle: xi + R_B^I R_C4^B [0, 0, -l] with R_B^I = Rz Ry Rx, R_C4^B = Ry Rx."""
    R = _rot(x[5], "z") @ _rot(x[4], "y") @ _rot(x[3], "x")
    return x[0:3] + R @ _rot(x[9], "y") @ _rot(x[8], "x") @ np.array([0.0, 0.0, -rope])


@pytest.mark.parametrize("fps, speed", [(30.0, 1.0), (10.0, 2.0), (24.0, 0.5)])
def test_frame_count(results_file, fps, speed):
    anim = FlightAnimation(results_file, fps=fps, speed=speed)
    assert anim.n_frames == round(DURATION * fps / speed)
    # the last frame shows the last second of the flight, never beyond the log
    assert anim.sample(anim.n_frames - 1) <= anim.t.size - 1
    assert anim.t[anim.sample(anim.n_frames - 1)] >= DURATION - 2 * speed / fps
    anim.close()


def test_drawn_geometry_is_the_logged_kinematics(results_file):
    res = Results.load(results_file)
    rope = res.meta["plant_parameters"]["geometry"]["rope_length"]
    anim = FlightAnimation(res, fps=30.0)
    for k in (0, 17, anim.n_frames // 2, anim.n_frames - 1):
        i = anim.draw(k)
        assert i == anim.sample(k)
        x = res.arrays["x"][i]
        drawn = np.array([v[0] for v in anim.load_point.get_data_3d()])
        np.testing.assert_allclose(drawn, _load_position(x, rope), rtol=0, atol=1e-9)
        rope_line = np.array(anim.rope.get_data_3d()).T
        np.testing.assert_allclose(rope_line[0], x[0:3], atol=1e-12)  # attached at xi
        np.testing.assert_allclose(np.linalg.norm(rope_line[1] - rope_line[0]), rope, rtol=1e-12)
        # the thrust arrows leave the groups along the tilted thrust directions
        arm = np.array(anim.arm.get_data_3d()).T
        assert np.linalg.norm(arm[2] - arm[0]) == pytest.approx(2 * 0.27761, rel=1e-3)
    anim.close()


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_has_every_frame(results_file, tmp_path, suffix):
    import imageio_ffmpeg

    out = tmp_path / f"flight{suffix}"
    info = animate(results_file, out, fps=10.0, speed=1.5, progress=False, size=(320, 240))
    assert info["frames"] == round(DURATION * 10.0 / 1.5)
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert frames == info["frames"]
    assert not list(tmp_path.glob(".*partial*"))


def test_follow_camera_centres_the_vehicle(results_file):
    anim = FlightAnimation(results_file, fps=5.0, follow=True, size=(320, 240))
    img = anim.frame(anim.n_frames - 1)
    assert img.shape == (240, 320, 4) and img[..., :3].std() > 5
    x = anim.x[anim.sample(anim.n_frames - 1)]
    assert np.mean(anim.ax.get_xlim()) == pytest.approx(x[0])
    assert np.mean(anim.ax.get_zlim()) == pytest.approx(x[2])
    anim.close()


def test_animate_rejects_bad_input(results_file, tmp_path):
    with pytest.raises(ValueError, match="--fps"):
        FlightAnimation(results_file, fps=0.0)
    with pytest.raises(ValueError, match="--speed"):
        FlightAnimation(results_file, speed=float("nan"))
    with pytest.raises(ValueError, match="expected a .mp4 or .gif"):
        animate(results_file, tmp_path / "x.avi", progress=False)


def test_report_is_self_contained(results_file, tmp_path):
    out = run_report(results_file, tmp_path / "report.html")
    text = out.read_text()
    # nothing fetched from the network: no external scripts, styles or images
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=[\"']?(https?:)?//", text)
    assert "Plotly.newPlot" in text
    # the shipped cascade estimates the disturbance: its figure shows d_hat against the force
    assert np.any(Results.load(results_file)["outer_disturbance"])
    for div in ("fig2", "fig3", "fig4", "fig5", "fig6", "tube", "disturbance"):
        assert f'id="{div}"' in text
    words = ("Acceptance", "rms_xy", "git_revision", "Departures from the paper", "outer.V")
    for word in (*words, "outer.disturbance_gain"):
        assert word in text
    # names and units of the results file
    assert "alpha_R [rad]" in text and "f_R [N]" in text


def test_departures_follow_the_configuration():
    from tiltrotor._config import to_table
    from tiltrotor.control.baselines import builtin_controllers, configure
    from tiltrotor.control.config import load_controller_config

    cfg = load_controller_config()
    keys = {d["key"] for d in departures(to_table(cfg))}
    assert {"outer.V", "outer.R", "outer.W"} <= keys
    paper_r = configure(cfg, builtin_controllers()["paper-r"].config, "")
    keys_r = {d["key"] for d in departures(to_table(paper_r))}
    assert "outer.V" not in keys_r and "outer.R" not in keys_r and "outer.W" in keys_r


@pytest.mark.parametrize(
    "old,new,field",
    [
        ("why = \"The paper's V", "reason = \"The paper's V", "departure[0].reason: unknown key"),
        ('key = "outer.R"\n', "", "departure[1].key: missing key"),
        ('paper = "hover"', 'paper = ["hover"]', "departure[7].paper: expected a finite number"),
        ('key = "outer.tilt_max"', 'key = "outer tilt"', "departure[6].key: expected a dotted"),
        ('key = "outer.tilt_max"', 'key = "outer.tilt"', "departure[6].key: outer.tilt: no such"),
        (
            "why = \"The commanded roll and pitch stay inside E's 0.5 rad with a margin the inner "
            'loop can fly."',
            'why = " "',
            "departure[6].why: empty",
        ),
        ("[[departure]]", "[[departures]]", "departures: unknown key"),
    ],
)
def test_a_malformed_departures_file_names_the_field(tmp_path, old, new, field):
    """params/departures.toml is validated like every TOML (issue 19): one line naming the
    file and the field of the bad entry."""
    from tiltrotor._config import ConfigError, to_table
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.plots.report import DEPARTURES_PATH, load_departures

    text = DEPARTURES_PATH.read_text()
    assert len(load_departures()) == text.count("[[departure]]")  # the shipped file is valid
    assert old in text, old
    bad = tmp_path / "departures.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError) as err:
        departures(to_table(load_controller_config()), path=bad)
    message = str(err.value)
    assert message.startswith(f"{bad}: ") and field in message and "\n" not in message, message


def _browser():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401
    except ImportError:
        return None, "selenium is not installed (pip install -e '.[test]')"
    if chromium is None or driver is None:
        return None, (
            "no headless browser: install Debian's chromium and chromium-driver "
            "(apt-get install chromium chromium-driver) to run the browser test"
        )
    return (chromium, driver), ""


def test_report_in_a_headless_browser(results_file, tmp_path):
    found, why = _browser()
    if found is None:
        pytest.skip(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    out = run_report(results_file, tmp_path / "report.html")
    opts = webdriver.ChromeOptions()
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--window-size=1280,2400",
        "--enable-unsafe-swiftshader",  # software WebGL for the 3-D view
        "--use-angle=swiftshader",
    ):
        opts.add_argument(arg)
    opts.binary_location = found[0]
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(found[1]), options=opts)
    try:
        driver.set_page_load_timeout(120)
        driver.get(out.resolve().as_uri())
        plots = driver.execute_script(
            "return document.querySelectorAll('.js-plotly-plot .main-svg').length"
        )
        gl = driver.execute_script(
            "const c = document.querySelector('#fig2 .gl-container canvas');"
            "return c ? [c.width, c.height] : null"
        )
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        png = driver.get_screenshot_as_png()
    finally:
        driver.quit()
    assert not errors, errors
    assert plots >= 6
    assert gl is not None and min(gl) > 100, "the 3-D view has no WebGL canvas"
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    assert img.std() > 10, "blank screenshot"


def test_cli_animate_and_report(results_file, tmp_path):
    out = tmp_path / "f.gif"
    cmd = [sys.executable, "-m", "tiltrotor.cli"]
    r = subprocess.run(
        [*cmd, "animate", str(results_file), "--out", str(out), "--fps", "4", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "12 frames" in r.stdout and out.stat().st_size > 0
    r = subprocess.run(
        [*cmd, "report", str(results_file), "--out", str(tmp_path / "r.html")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0 and (tmp_path / "r.html").exists()
    r = subprocess.run(
        [*cmd, "animate", str(tmp_path / "none.nc")], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "no such results file" in r.stderr
