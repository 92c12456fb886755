"""tools/gen_tf2_msgs.py, the Makefile's tf2_msgs step: a build from the message definition
into a fresh prefix loads (its own check imports it from there in a new interpreter), and
with the package installed the step does nothing.  The installed package is exercised on
/tf by test_ros_interface.py."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "gen_tf2_msgs.py"
TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("gen_tf2_msgs", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_installed_in_this_environment_and_idempotent(tool, capsys):
    assert tool.MSG_DEFINITION == "geometry_msgs/TransformStamped[] transforms\n"
    assert tool.installed(Path(sys.prefix)), "tf2_msgs not generated: run make venv"
    assert tool.main(["--prefix", sys.prefix]) == 0
    assert "is installed in" in capsys.readouterr().out


@pytest.mark.slow
def test_build_from_the_definition_into_a_fresh_prefix(tool, tmp_path, capsys):
    prefix = tmp_path / "prefix"
    assert not tool.installed(prefix)
    assert tool.main(["--prefix", str(prefix)]) == 0, capsys.readouterr().err
    assert "generated and installed" in capsys.readouterr().out
    assert tool.installed(prefix)
    libs = sorted(p.name for p in (prefix / "lib").glob("libtf2_msgs__*.so"))
    assert libs == [f"libtf2_msgs__rosidl_{k}.so" for k in (
        "generator_c", "generator_py", "typesupport_c", "typesupport_fastrtps_c",
        "typesupport_introspection_c")]
    desc = json.loads((prefix / "share" / "tf2_msgs" / "msg" / "TFMessage.json").read_text())
    assert desc["type_hashes"][0]["hash_string"] == TF_MESSAGE_HASH
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" /
            "tf2_msgs").is_file()
    assert tool.main(["--prefix", str(prefix)]) == 0
    assert "already" in capsys.readouterr().out
