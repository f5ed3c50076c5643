from setuptools import find_packages, setup

package_name = "hydro_trajectory"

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
    description="Reference trajectories (eq. 44, minimum jerk, hold) and the trajectory node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "trajectory_node = hydro_trajectory.trajectory_node:main",
        ],
    },
)
