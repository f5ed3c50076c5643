from setuptools import find_packages, setup

package_name = "hydro_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["fastdds_profiles.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="hydro team",
    maintainer_email="hydro@example.com",
    description=("ROS 2 support of the hydro nodes: message encoding, executor, parameter declaration, node "
                 "base class."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hydro-shm-clean = hydro_ros.shm_clean:main",
        ],
    },
)
