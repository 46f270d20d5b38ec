from glob import glob

from setuptools import find_packages, setup

package_name = "minebl_ros"

PARAM_FILES = sorted(glob("params/*.yaml") + glob("params/*.xml") + glob("params/*.json"))

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/params", PARAM_FILES),
        ("share/" + package_name + "/params/scenarios", sorted(glob("params/scenarios/*.yaml"))),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
        ("share/" + package_name + "/models", sorted(glob("models/*.onnx") + glob("models/*.md"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="minebl maintainers",
    maintainer_email="maintainers@minebl.invalid",
    description="MineBL-ROS: depth-camera localization from battery-free retroreflective balls.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "camera_node = minebl_ros.nodes.camera_node:main",
            "detector_node = minebl_ros.nodes.detector_node:main",
            "ranging_node = minebl_ros.nodes.ranging_node:main",
            "pose_solver_node = minebl_ros.nodes.pose_solver_node:main",
            "minebl = minebl_ros.cli:main",
        ],
    },
)
