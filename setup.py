"""rtm3d_ros: one ament_python package holding rtm3d_core, msg_adapters and the rclpy node."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rtm3d_ros"

# (console script name, module:function). `ros2 run rtm3d_ros <name>` finds these in lib/rtm3d_ros.
CONSOLE_SCRIPTS = [
    ("rtm3d-solve-sample", "rtm3d_core.cli.solve_sample:main"),
    ("rtm3d-eval", "rtm3d_core.cli.eval:main"),
    ("rtm3d-eval-tracking", "rtm3d_core.cli.eval_tracking:main"),
    ("rtm3d_node", "rtm3d_ros.node:main"),
    ("rtm3d-train", "rtm3d_core.cli.train:main"),
    ("rtm3d-detect", "rtm3d_core.cli.detect:main"),
    ("rtm3d-checkpoint", "rtm3d_core.cli.checkpoint:main"),
    ("rtm3d-replay", "rtm3d_ros.replay:main"),
    ("rtm3d-make-bag", "rtm3d_ros.make_bag:main"),
    ("rtm3d-play", "rtm3d_ros.play:main"),
    ("rtm3d-synth", "rtm3d_core.cli.synth:main"),
    ("rtm3d-demo", "rtm3d_ros.demo:main"),
    ("rtm3d-calibrate", "rtm3d_core.cli.calibrate:main"),
    ("rtm3d-export", "rtm3d_core.cli.export:main"),
    ("rtm3d-quantize", "rtm3d_core.cli.quantize:main"),
    ("rtm3d-import", "rtm3d_core.cli.import_km3d:main"),
    ("rtm3d_lifecycle_node", "rtm3d_ros.lifecycle_node:main"),
]


def _data_files():
    files = [
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ]
    # models/ holds the demo checkpoint, the node's and replay's default `checkpoint`.
    for folder in ("launch", "config", "models"):
        found = sorted(p for p in glob(f"{folder}/*") if not p.endswith("~"))
        if found:
            files.append((f"share/{PACKAGE}/{folder}", found))
    return files


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["rtm3d_core", "rtm3d_core.*", "msg_adapters", "msg_adapters.*",
                                    "rtm3d_ros", "rtm3d_ros.*"]),
    data_files=_data_files(),
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="rtm3d maintainers",
    maintainer_email="maintainers@rtm3d.dev",
    description="RTM3D monocular 3D detection as a ROS 2 Jazzy node",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in CONSOLE_SCRIPTS]},
)
