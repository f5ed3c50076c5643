from setuptools import find_packages, setup

package_name = "hydro_bringup"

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
    description="Runner, launcher, metrics, bag recording and reports of the hydro stack.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hydro-sim = hydro_bringup.sim:main",
            "hydro-compare = hydro_bringup.compare:main",
            "hydro-demo = hydro_bringup.demo:main",
            "hydro-stack = hydro_bringup.stack:main",
            "hydro-record = hydro_bringup.recorder_node:cli_main",
            "recorder_node = hydro_bringup.recorder_node:main",
            "hydro-replay = hydro_bringup.replay_node:cli_main",
            "replay_node = hydro_bringup.replay_node:main",
            "hydro-report = hydro_bringup.report:main",
        ],
    },
)
