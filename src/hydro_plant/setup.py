from glob import glob

from setuptools import find_packages, setup

package_name = "hydro_plant"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/urdf", glob("hydro_plant/urdf/*.urdf")),
    ],
    package_data={package_name: ["urdf/*.urdf"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="hydro team",
    maintainer_email="hydro@example.com",
    description="Hydraulic manipulator simulator: pinocchio rigid-body dynamics, servo valves, cylinders and motors.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_node = hydro_plant.plant_node:main",
        ],
    },
)
