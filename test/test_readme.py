"""The README's examples run as written (issue 22): every fenced ``sh`` and ``python`` block
is extracted and run, on short inputs where the example is long, so that an example that
stops working fails here.

The commands run in a scratch folder that links the repository's ``maps/``, ``config/`` and
``bags/``, against the source tree under test: ``bathy_fix`` is ``python -m bathy_fix`` and
``fix_node`` / ``ekf_node`` / ``sim_node`` are ``python -m bathy_fix.ros.<node>`` (what the
console scripts in ``.venv/bin`` run once ``make venv`` has installed this tree).  Long
inputs are shortened by the exact substitutions in :data:`SHORTEN`, each of which must
match, so that an edited example is not silently run at full length.  ``make`` itself is
not run (it would rebuild the venv this suite runs in): its targets are checked instead.
The live pipeline (fix_node, ekf_node and sim_node on ``/clock``) plays a 20 s mission and
must publish fixes and filtered odometry.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: A README command's program -> the Python module it runs from the source tree.
PROGRAMS = {"bathy_fix": "bathy_fix", "fix_node": "bathy_fix.ros.fix_node",
            "ekf_node": "bathy_fix.ros.ekf_node", "sim_node": "bathy_fix.ros.sim_node"}

#: Exact substitutions that shorten the long examples (each must occur in the README).
SHORTEN = {
    "--duration 300": "--duration 20",
    "--heading all --out infomap": "--heading all --headings 2 --step 25 --out infomap",
}


def blocks() -> list[tuple[str, str]]:
    """The README's fenced blocks: (language, text), in order."""
    return re.findall(r"^```(\w*)\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def commands(text: str) -> list[str]:
    """The shell lines of a block: continuations joined, comments and blanks dropped."""
    out = []
    for line in text.replace("\\\n", " ").splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _sh_blocks() -> dict[str, list[str]]:
    """The sh blocks by what they show (each must be one of these: a new block needs a test)."""
    kinds: dict[str, list[str]] = {}
    for lang, text in blocks():
        if lang != "sh":
            continue
        lines = commands(text)
        if all(ln.startswith("make ") for ln in lines):
            kind = "make"
        elif any(ln.startswith("source .venv") for ln in lines):
            kind = "help"
        elif any("use_sim_time:=true" in ln for ln in lines):
            kind = "recorded"
        elif all(ln.split()[0] in ("fix_node", "ekf_node") for ln in lines):
            kind = "vehicle"
        elif any(ln.startswith("bathy_fix simulate") for ln in lines):
            kind = "offline"
        else:
            raise AssertionError(f"README sh block without a test: {lines}")
        assert kind not in kinds, f"two README blocks of kind {kind}"
        kinds[kind] = lines
    return kinds


@pytest.fixture
def workdir(tmp_path) -> Path:
    for name in ("maps", "config", "bags"):
        (tmp_path / name).symlink_to(REPO / name)
    return tmp_path


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")


def _shorten(line: str) -> str:
    for a, b in SHORTEN.items():
        line = line.replace(a, b)
    return line


def _argv(line: str) -> list[str]:
    words = shlex.split(line)
    assert words[0] in PROGRAMS, line
    return [sys.executable, "-m", PROGRAMS[words[0]], *words[1:]]


def _bash(line: str, cwd: Path) -> subprocess.CompletedProcess:
    prelude = "".join(f'{p}() {{ "{sys.executable}" -m {m} "$@"; }}\n'
                      for p, m in PROGRAMS.items())
    return subprocess.run(["bash", "-c", prelude + "set -euo pipefail\n" + line], cwd=cwd,
                          env=_env(), capture_output=True, text=True, timeout=600)


# ----------------------------------------------------------------------------- checks
def test_readme_starts_with_make_demo_and_make_test():
    first = blocks()[0]
    assert first[0] == "sh" and commands(first[1]) == ["make demo", "make test"]
    make = (REPO / "Makefile").read_text()
    assert re.search(r"^demo:", make, re.M) and re.search(r"^test:", make, re.M)
    assert "bathy_fix.cli.warmup" in make  # make venv compiles the kernels, as it says


def test_every_block_has_a_test_and_every_shortening_applies():
    kinds = _sh_blocks()
    assert set(kinds) == {"make", "help", "vehicle", "recorded", "offline"}
    assert [lang for lang, _ in blocks() if lang not in ("sh", "python")] == []
    text = README.read_text()
    for a in SHORTEN:
        assert a in text, f"SHORTEN entry {a!r} no longer matches the README"


def test_help_block(workdir):
    lines = _sh_blocks()["help"]
    assert lines[0] == "source .venv/bin/activate"
    for line in lines[1:]:
        r = _bash(line, workdir)
        assert r.returncode == 0, (line, r.stderr)
        assert "usage:" in r.stdout, line
    assert (workdir / "maps").exists()


def test_python_block(workdir):
    (code,) = [text for lang, text in blocks() if lang == "python"]
    r = subprocess.run([sys.executable, "-c", code], cwd=workdir, env=_env(),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    status = r.stdout.split()[0]
    assert status == "ok", r.stdout


@pytest.mark.slow
def test_offline_block(workdir):
    for line in _sh_blocks()["offline"]:
        r = _bash(_shorten(line), workdir)
        assert r.returncode == 0, (line, r.stdout[-2000:], r.stderr[-2000:])
        assert "warning" not in r.stderr, (line, r.stderr)
    for f in ("mission/metadata.yaml", "replay/summary.json", "replay/report.png",
              "infomap/infomap.tif", "route/route.json", "route/route.png"):
        assert (workdir / f).is_file(), f


# ----------------------------------------------------------------------------- the nodes
class _Listener:
    """A private rclpy context with a node counting the pipeline's outputs."""

    def __init__(self):
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data  # best effort: matches any publisher

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("readme_listener", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.count = {"/bathy_fix/fix": 0, "/odometry/filtered": 0}
        for topic, kind in (("/bathy_fix/fix", PoseWithCovarianceStamped),
                            ("/odometry/filtered", Odometry)):
            self.node.create_subscription(kind, topic, lambda m, t=topic: self._got(t),
                                          qos_profile_sensor_data)

    def _got(self, topic: str) -> None:
        self.count[topic] += 1

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.1)
        return cond()

    def publishers_up(self) -> bool:
        return all(self.node.count_publishers(t) >= 1 for t in self.count)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _start(line: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(_argv(line), cwd=cwd, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _stop(procs: list[subprocess.Popen]) -> list[tuple[int, str]]:
    """Ctrl-C every node; (exit code, output) of each."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    out = []
    for p in procs:
        try:
            text, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            text, _ = p.communicate()
        out.append((p.returncode, text))
    return out


@pytest.mark.slow
def test_vehicle_block_nodes_start_and_stop(workdir):
    lines = _sh_blocks()["vehicle"]
    listener = _Listener()
    procs = [_start(ln, workdir) for ln in lines]
    try:
        up = listener.spin_until(listener.publishers_up, 120.0)
    finally:
        results = _stop(procs)
        listener.close()
    assert up, results
    for line, (rc, text) in zip(lines, results):
        assert rc == 0, (line, text[-2000:])
        assert "Traceback" not in text


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("readme") / "short"
    r = subprocess.run([sys.executable, "-m", "bathy_fix", "simulate", "--map",
                        str(REPO / "maps" / "demo_bay.tif"), "--duration", "20", "--seed", "1",
                        "--out", str(out)], env=_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_live_pipeline_on_a_recorded_bag(workdir, short_bag):
    """The recorded-missions block as written, on a 20 s bag instead of bags/demo: sim_node
    plays it with /clock, the nodes run on it, fixes and filtered odometry come out."""
    lines = [ln.rstrip(" &") for ln in _sh_blocks()["recorded"]]
    *nodes, player = lines
    assert player.startswith("sim_node") and "bags/demo" in player
    player = player.replace("bags/demo", str(short_bag))
    listener = _Listener()
    procs = [_start(ln, workdir) for ln in nodes]
    try:
        play = _start(player, workdir)
        listener.spin_until(lambda: play.poll() is not None, 180.0)  # listening meanwhile
        listener.spin_until(lambda: False, 2.0)  # the last pings' fixes
        played = _stop([play])[0]
    finally:
        results = _stop(procs)
        listener.close()
    assert played[0] == 0, played[1][-2000:]
    # 40 pings; on a loaded machine a few miss max_ping_age_sec (0.5 s of bag time)
    assert listener.count["/bathy_fix/fix"] >= 10, (listener.count, results)
    assert listener.count["/odometry/filtered"] >= 20, listener.count
    for line, (rc, text) in zip(nodes, results):
        assert rc == 0, (line, text[-2000:])
        assert "every ping so far" not in text, text[-2000:]


# ----------------------------------------------------------------------------- the prose
def test_links_resolve_and_no_design_notes_outside_the_repository():
    """Every relative link of the README exists; nothing in the repository cites design notes
    it does not carry (item 6: the project's own are docs/design.md)."""
    text = README.read_text()
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if "://" not in target:
            assert (REPO / target).exists(), target
    assert (REPO / "docs" / "design.md").is_file()
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    citing = []
    for f in files:
        p = REPO / f
        if p.suffix in (".py", ".md", ".yaml", ".cfg", ".toml", ".txt") and p.is_file():
            if "DESIGN" + ".md" in p.read_text(errors="replace"):
                citing.append(f)
    assert citing == []


def test_the_route_csv_format_is_in_the_readme():
    text = " ".join(README.read_text().split())
    assert "The route CSV has a header row naming its columns: `x`, `y`" in text
    assert "`altitude`" in text and "`heading`" in text
    assert "above the vertical datum" in text
