from setuptools import find_packages, setup

package_name = "hydro_analysis"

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
    description=("ROS-free analysis of hydro runs: metrics, reports and figures from bags, in-process runners "
                 "(hydro-sim, hydro-compare, hydro-campaign)."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hydro-sim = hydro_analysis.sim:main",
            "hydro-compare = hydro_analysis.compare:main",
            "hydro-report = hydro_analysis.report:main",
            "hydro-campaign = hydro_analysis.campaign:main",
            "hydro-robustness = hydro_analysis.robustness:main",
        ],
    },
)
