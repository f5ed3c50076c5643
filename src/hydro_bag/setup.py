from setuptools import find_packages, setup

package_name = "hydro_bag"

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
    description=("rosbag2 bags: recording the hydro stack's topics as rosbag2 Jazzy writes them, reading what "
                 "rosbag2 writes (metadata 1-9, MCAP and sqlite3, zstd), replay and hydro-bag info."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hydro-bag = hydro_bag.baginfo:main",
            "hydro-record = hydro_bag.recorder_node:cli_main",
            "recorder_node = hydro_bag.recorder_node:main",
            "hydro-replay = hydro_bag.replay_node:cli_main",
            "replay_node = hydro_bag.replay_node:main",
        ],
    },
)
