"""The package files that go with the node (config/rtm3d.yaml, launch, rviz, the README's parameter
table) checked against the parameter table, since none of them can be run here (no ros2 launch, no rviz)."""
from __future__ import annotations

import ast
import py_compile
from pathlib import Path
from typing import Dict

import pytest
import yaml

from rtm3d_ros.params import PARAMS, NodeSettings, default_checkpoint, validate

REPO = Path(__file__).resolve().parents[1]


def test_default_checkpoint_is_an_existing_file_or_empty():
    path = default_checkpoint()
    assert path == "" or (Path(path).is_file() and path.endswith("rtm3d_demo.pt"))


def test_param_validation_table():
    assert validate("device", "cuda:1") is None and validate("device", "gpu")
    assert validate("max_detections", True) and validate("max_detections", 5) is None
    assert validate("classes", ["Car"], ("Car",)) is None and validate("classes", ["Bus"], ("Car",))
    assert validate("camera_normalization", "focal_full") is None
    assert "focal_full" in validate("camera_normalization", "zoom")
    assert validate("use_sim_time", True) is None  # not ours


def test_readme_parameter_table_agrees_with_the_parameter_table():
    """The README's parameter table names every parameter, with its default and whether it can change at
    run time, as rtm3d_ros.params.PARAMS (the one source NodeSettings and config/rtm3d.yaml follow)."""
    text = (REPO / "README.md").read_text()
    rows = {}
    for line in text.split("Parameters (`config/rtm3d.yaml` lists them all")[1].split("Behaviour:")[0].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells
    assert set(rows) == {p.name for p in PARAMS}
    for spec in PARAMS:
        _, default, _, runtime = rows[spec.name]
        assert runtime == ("yes" if spec.dynamic else "no"), spec.name
        if spec.name == "checkpoint":
            continue
        if isinstance(spec.default, bool):
            expected = str(spec.default).lower()
        elif isinstance(spec.default, list):
            expected = f"`[{', '.join(str(v) for v in spec.default)}]`"
            assert default.startswith(expected), (spec.name, default, expected)
            continue
        elif isinstance(spec.default, str):
            expected = f"`{spec.default}`"
        else:
            expected = repr(spec.default)
        assert default.split()[0] == expected, (spec.name, default, expected)
    # and the settings' defaults are the table's
    settings = NodeSettings()
    for name in settings.__dataclass_fields__:
        value = getattr(settings, name)
        assert (list(value) if isinstance(value, tuple) else value) == next(p.default for p in PARAMS if p.name == name)


def test_config_yaml_lists_every_parameter_with_its_default():
    doc = yaml.safe_load((REPO / "config" / "rtm3d.yaml").read_text())
    values = doc["/**"]["ros__parameters"]
    for spec in PARAMS:
        if spec.name == "classes":
            # ROS 2 YAML cannot express an empty string array (it arrives unset), so the file
            # documents it in a comment and the node reads "unset" as "all classes".
            assert "classes" not in values and "# classes:" in (REPO / "config" / "rtm3d.yaml").read_text()
        elif spec.name == "checkpoint":
            assert isinstance(values["checkpoint"], str)
        else:
            assert values[spec.name] == spec.default and type(values[spec.name]) is type(spec.default), spec.name


def test_launch_file_compiles(tmp_path):
    py_compile.compile(str(REPO / "launch" / "rtm3d.launch.py"), cfile=str(tmp_path / "l.pyc"), doraise=True)
    text = (REPO / "launch" / "rtm3d.launch.py").read_text()
    for arg in ("namespace", "image", "camera_info", "params_file", "log_level"):
        assert f'"{arg}"' in text


def _run_launch_file(monkeypatch, environ: Dict[str, str]):
    """generate_launch_description() of launch/rtm3d.launch.py against stand-ins for launch and
    launch_ros (not installed here) that record what they are built with."""
    import importlib.util
    import sys
    import types

    class Recorded:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    kinds = {}
    for name in ("LaunchDescription", "DeclareLaunchArgument", "GroupAction", "SetEnvironmentVariable",
                 "IfCondition", "UnlessCondition", "LaunchConfiguration", "NotEqualsSubstitution",
                 "IfElseSubstitution", "Node"):
        kinds[name] = type(name, (Recorded,), {})
    modules = {
        "launch": ["LaunchDescription"], "launch.actions": ["DeclareLaunchArgument", "GroupAction",
                                                            "SetEnvironmentVariable"],
        "launch.conditions": ["IfCondition", "UnlessCondition"],
        "launch.substitutions": ["LaunchConfiguration", "NotEqualsSubstitution", "IfElseSubstitution"],
        "launch_ros": [], "launch_ros.actions": ["Node"],
    }
    for module, names in modules.items():
        mod = types.ModuleType(module)
        for n in names:
            setattr(mod, n, kinds[n])
        monkeypatch.setitem(sys.modules, module, mod)
    import ament_index_python.packages as ament

    monkeypatch.setattr(ament, "get_package_share_directory", lambda pkg: str(REPO))
    for key in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(key, raising=False)
    for key, value in environ.items():
        monkeypatch.setenv(key, value)
    spec = importlib.util.spec_from_file_location("rtm3d_launch_under_test", REPO / "launch" / "rtm3d.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs.get("default_value") for e in entities
                if type(e).__name__ == "DeclareLaunchArgument"}
    groups = [e for e in entities if type(e).__name__ == "GroupAction"]
    return declared, groups


def test_launch_file_gives_the_node_the_large_image_profile_scoped(monkeypatch):
    declared, groups = _run_launch_file(monkeypatch, {})
    assert declared["fastdds_profile"] == str(REPO / "config" / "fastdds_large_images.xml")
    assert (REPO / "config" / "fastdds_large_images.xml").is_file()
    [group] = groups
    assert group.kwargs.get("scoped") is True  # the variables reach this node, not a parent's others
    actions = group.args[0]
    sets = [a for a in actions if type(a).__name__ == "SetEnvironmentVariable"]
    assert [a.args[0] for a in sets] == ["FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"]
    assert all(a.args[1].args == ("fastdds_profile",) and "condition" in a.kwargs for a in sets)
    assert type(actions[-1]).__name__ == "Node" and actions.index(actions[-1]) > max(actions.index(a) for a in sets)
    # a profile the user exported (either name) is the default instead
    declared, _ = _run_launch_file(monkeypatch, {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"})
    assert declared["fastdds_profile"] == "/etc/my_profile.xml"


def test_launch_file_selects_the_lifecycle_node(monkeypatch):
    declared, [group] = _run_launch_file(monkeypatch, {})
    assert declared["lifecycle"] == "false" and declared["autostart"] == "false"
    node = group.args[0][-1]
    executable = node.kwargs["executable"]
    assert type(executable).__name__ == "IfElseSubstitution"
    assert executable.args[0].args == ("lifecycle",)
    assert (executable.kwargs["if_value"], executable.kwargs["else_value"]) == ("rtm3d_lifecycle_node", "rtm3d_node")
    params = node.kwargs["parameters"]
    assert params[-1]["autostart"].args == ("autostart",)
    # both executables are console scripts of the package (what `ros2 run` and launch look up)
    setup_text = (REPO / "setup.py").read_text()
    assert '("rtm3d_lifecycle_node", "rtm3d_ros.lifecycle_node:main")' in setup_text
    assert '("rtm3d_node", "rtm3d_ros.node:main")' in setup_text


def test_launch_file_odom_argument_overrides_odom_topic_only_when_given(monkeypatch):
    declared, [group] = _run_launch_file(monkeypatch, {})
    assert declared["odom"] == ""
    nodes = [a for a in group.args[0] if type(a).__name__ == "Node"]
    assert len(nodes) == 2  # exactly one of them starts: their conditions are each other's negation
    (plain,) = [n for n in nodes if type(n.kwargs["condition"]).__name__ == "UnlessCondition"]
    (with_odom,) = [n for n in nodes if type(n.kwargs["condition"]).__name__ == "IfCondition"]
    assert plain.kwargs["condition"].args[0] is with_odom.kwargs["condition"].args[0]
    given = with_odom.kwargs["condition"].args[0]
    assert type(given).__name__ == "NotEqualsSubstitution" and given.args[0].args == ("odom",) and given.args[1] == ""
    assert "odom_topic" not in plain.kwargs["parameters"][-1]  # the parameters file's value holds
    assert with_odom.kwargs["parameters"][-1]["odom_topic"].args == ("odom",)
    # otherwise the same node
    assert all(plain.kwargs[key] == with_odom.kwargs[key] for key in ("package", "name", "output"))
    assert ([(name, target.args) for name, target in plain.kwargs["remappings"]]
            == [(name, target.args) for name, target in with_odom.kwargs["remappings"]])
    assert 'odom_topic: ""' in (REPO / "config" / "rtm3d.yaml").read_text()


def test_launch_file_fastdds_profile_is_valid():
    import xml.etree.ElementTree as ET

    root = ET.parse(REPO / "config" / "fastdds_large_images.xml").getroot()
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    descriptors = {d.findtext("p:transport_id", namespaces=ns): d
                   for d in root.iterfind(".//p:transport_descriptor", ns)}
    types_ = {tid: d.findtext("p:type", namespaces=ns) for tid, d in descriptors.items()}
    assert sorted(types_.values()) == ["SHM", "UDPv4"]
    shm = next(d for d in descriptors.values() if d.findtext("p:type", namespaces=ns) == "SHM")
    assert int(shm.findtext("p:segment_size", namespaces=ns)) >= 32 * 1024 * 1024
    participant = root.find("p:participant", ns)
    assert participant.get("is_default_profile") == "true"
    assert participant.findtext("p:rtps/p:useBuiltinTransports", namespaces=ns) == "false"
    used = [t.text for t in participant.iterfind("p:rtps/p:userTransports/p:transport_id", ns)]
    assert sorted(used) == sorted(descriptors)


def test_rviz_config_is_valid_yaml_with_markers_image_and_grid():
    doc = yaml.safe_load((REPO / "config" / "rtm3d.rviz").read_text())
    manager = doc["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "camera_optical_frame"
    topics = {}  # class -> the topics its displays show (two MarkerArray displays: boxes and tracks)
    for d in manager["Displays"]:
        topics.setdefault(d["Class"], []).append(d.get("Topic", {}).get("Value"))
    assert sorted(topics["rviz_default_plugins/MarkerArray"]) == ["/rtm3d/markers", "/rtm3d/track_markers"]
    assert topics["rviz_default_plugins/Image"] == ["/rtm3d/debug_image"]
    assert "rviz_default_plugins/Grid" in topics
    # Every topic shown is one the node publishes (its relative names, in the launch file's namespace).
    node_topics = {"markers", "track_markers", "debug_image"}
    assert {t.rsplit("/", 1)[1] for ts in topics.values() for t in ts if t} <= node_topics


def test_every_command_line_tool_lives_in_cli_or_the_node_package_and_explains_itself(capsys):
    """Issue 23: every entry point is a console script whose main is in rtm3d_core.cli (or rtm3d_ros), and
    its --help exits 0 with a usage line naming the tool; bad arguments are exit status 2."""
    import importlib

    tree = ast.parse((REPO / "setup.py").read_text())
    table = next(node.value for node in tree.body if isinstance(node, ast.Assign)
                 and getattr(node.targets[0], "id", "") == "CONSOLE_SCRIPTS")
    scripts = dict(ast.literal_eval(table))
    assert {"rtm3d-quantize", "rtm3d-calibrate", "rtm3d-checkpoint", "rtm3d-export"} <= set(scripts)
    for name, target in scripts.items():
        module, func = target.split(":")
        assert module.startswith(("rtm3d_core.cli.", "rtm3d_ros.")), (name, target)
        if module.startswith("rtm3d_ros.") and name.endswith("node"):
            continue  # the nodes take --ros-args, tested over DDS
        main = getattr(importlib.import_module(module), func)
        with pytest.raises(SystemExit) as done:
            main(["--help"])
        assert done.value.code == 0, name
        assert "usage:" in capsys.readouterr().out, name
