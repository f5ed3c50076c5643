from glob import glob

from setuptools import find_packages, setup

package_name = "hydro_model"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/urdf", glob("hydro_model/urdf/*.urdf")),
    ],
    package_data={package_name: ["urdf/*.urdf"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="hydro team",
    maintainer_email="hydro@example.com",
    description=("ROS-free model of a hydraulic manipulator: rigid body from the URDF (pinocchio), servo "
                 "valves, cylinders and motors, hydraulics, disturbances, reference trajectories."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
        ],
    },
)
