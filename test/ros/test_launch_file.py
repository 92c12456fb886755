"""launch/bathy_fix.launch.py without ROS launch (not a wheel): it parses, starts exactly
console scripts of this package with shipped parameter files, and setup.py installs it under
share/bathy_fix/launch."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "launch" / "bathy_fix.launch.py"


def _assigned(tree: ast.Module, name: str):
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name
                                                for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{LAUNCH.name} assigns no {name}")


def _setup_kwargs() -> dict:
    """setup()'s keyword arguments, as setup.py computes them (setup() not run)."""
    code = ("import json, setuptools\n"
            "setuptools.setup = lambda **kw: print(json.dumps({k: kw[k] for k in "
            "('data_files', 'entry_points')}))\n"
            "exec(compile(open('setup.py').read(), 'setup.py', 'exec'), "
            "{'__file__': 'setup.py', '__name__': '__main__'})\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_launch_file_nodes_are_console_scripts_with_shipped_configs():
    tree = ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in funcs
    nodes = _assigned(tree, "NODES")
    scripts = {s.split("=")[0].strip()
               for s in _setup_kwargs()["entry_points"]["console_scripts"]}
    assert [n for n, _ in nodes] == ["fix_node", "ekf_node"]
    assert {n for n, _ in nodes} <= scripts
    for _, shipped in nodes:
        assert (REPO / "config" / shipped).is_file(), shipped
    assert _assigned(tree, "PACKAGE") == "bathy_fix"
    args = {c.args[0].value for c in ast.walk(tree) if isinstance(c, ast.Call)
            and getattr(c.func, "id", None) == "DeclareLaunchArgument"}
    assert args == {"namespace", "params_file", "use_sim_time"}


def test_setup_installs_the_launch_file():
    data = dict((d, files) for d, files in _setup_kwargs()["data_files"])
    assert data["share/bathy_fix/launch"] == ["launch/bathy_fix.launch.py"]
