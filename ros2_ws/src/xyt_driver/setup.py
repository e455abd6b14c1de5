"""ament_python package xyt_driver."""

from glob import glob

from setuptools import find_packages, setup

package_name = "xyt_driver"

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
    description="Drivers for the PI C-863 (X, Y) and SmarAct MCS (Theta) controllers, their byte-level emulators, and the simulated XYTheta stage.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "driver_node = xyt_driver.driver_node:main",
            "emulate_controllers = xyt_driver.emulate_controllers:main",
            "sim_stage = xyt_driver.sim_stage:main",
        ],
    },
)
