"""ament_python package xyt_vision."""

from glob import glob

from setuptools import find_packages, setup

package_name = "xyt_vision"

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
    description="Microsphere centroid finder, the vision node, the simulated microscope camera and image sources.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "vision_node = xyt_vision.vision_node:main",
            "sim_camera = xyt_vision.sim_camera:main",
            "image_publisher = xyt_vision.image_publisher:main",
            "camera_node = xyt_vision.camera_node:main",
        ],
    },
)
