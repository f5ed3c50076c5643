from setuptools import find_packages, setup

package_name = "hydro_plant"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="hydro team",
    maintainer_email="hydro@example.com",
    description="The hydraulic manipulator simulator and its ROS 2 node (the piece a real arm replaces).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_node = hydro_plant.plant_node:main",
        ],
    },
)
