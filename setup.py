"""ament_python package setup for running_load."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "running_load"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        # wrappers of lib/running_load's console scripts, so that they are on PATH too (colcon's
        # setup adds <prefix>/bin to PATH; `make venv` copies them to .venv/bin)
        ("bin", sorted(glob("bin/*"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="running_load developers",
    maintainer_email="running-load@example.org",
    description="Step-by-step running load (vertical ground reaction force) estimation from one trunk-worn IMU",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "stance_detector = running_load.nodes.stance_detector:main",
            "load_estimator = running_load.nodes.load_estimator:main",
            "replay_bag = running_load.nodes.replay_bag:main",
            "estimate_csv = running_load.cli.estimate_csv:main",
            "import_csv = running_load.cli.import_csv:main",
            "reprocess_bag = running_load.cli.reprocess_bag:main",
            "calibrate_athlete = running_load.cli.calibrate_athlete:main",
            "import_trc = running_load.cli.import_trc:main",
            "live_demo = running_load.cli.live_demo:main",
            "compile_kernels = running_load.cli.compile_kernels:main",
        ],
    },
)
