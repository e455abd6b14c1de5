"""ament_python package xyt_calibration."""

from glob import glob

from setuptools import find_packages, setup

package_name = "xyt_calibration"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="xyt maintainers",
    maintainer_email="xyt-maintainers@femto-st.example.org",
    description="Kinematic calibration (self and classical, differential evolution), ISO 9283 validation, inverse kinematics, session recording and replay.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "calibration_node = xyt_calibration.calibration_node:main",
            "calibrate = xyt_calibration.self_calib:main",
            "self_calib = xyt_calibration.self_calib:main",  # calibrate's former name: an alias
            "identify = xyt_calibration.identify_cli:main",
            "demo = xyt_calibration.demo:main",
        ],
    },
)
