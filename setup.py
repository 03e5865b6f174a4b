"""trolley-env: two robots carrying a queue of nested luggage trolleys, as a Gymnasium environment."""

from pathlib import Path

from setuptools import setup

README = Path(__file__).with_name("README.md")

setup(
    name="trolley-env",
    version="0.1.0",
    description="PyBullet Gymnasium environment and reference controllers for collaborative trolley transport",
    long_description=README.read_text() if README.exists() else "",
    long_description_content_type="text/markdown",
    license="MIT",
    python_requires=">=3.11",  # what the tests run on; constraints.txt's numpy and scipy need it
    packages=[
        "trolley_env",
        "trolley_env.planning",
        "trolley_env.safety",
        "trolley_env.backends",
        "trolley_env.real",
        "trolley_env.evaluation",
        "trolley_env.evaluation.sweep",
        "trolley_env.configs",
        "baselines",
        "agents",
    ],
    # The YAML configs and built-in scenarios live in the top-level configs/ folder and ship inside the
    # package as trolley_env.configs, so they are found after a plain (non-editable) install too.
    package_dir={"trolley_env.configs": "configs"},
    package_data={
        "trolley_env.configs": ["*.yaml", "*.json5", "scenarios/*.yaml", "sweeps/*.yaml"],
        "agents": ["pretrained/*/*"],
    },
    install_requires=[
        "numpy>=2.0",  # the shipped policies' statistics (vecnormalize.pkl) are numpy 2 pickles
        "numba>=0.60",
        "scipy>=1.13",  # the first built for numpy 2
        "gymnasium>=1.1",  # make_vec's autoreset modes (gymnasium.vector.AutoresetMode)
        "pybullet>=3.2.7",  # the first wheel built for numpy 2
        "pyelftools>=0.29",  # finds PyBullet's C API in its module (trolley_env/backends/bullet_capi.py)
        "pyyaml>=6.0",
        "rsplan>=1.0.10",
        "casadi>=3.6.6",  # the first wheels with the daqp QP plugin (configs/controller.yaml's qpsol)
        "matplotlib>=3.8.4",  # the first for numpy 2
        "tqdm>=4.60",
    ],
    extras_require={
        # PPO: install torch==2.13.0 (the CPU build) first, see README.
        "rl": ["stable-baselines3>=2.6", "torch>=2.3", "tensorboard>=2.10"],  # SB3 2.6: numpy 2 and gymnasium 1.1
        # the robot link (TrolleyQueueReal-v0, the emulator); in "test" too, so no link test is skipped;
        # zenoh 1.5 is the first with Publisher.matching_status (the preflight's and reset's subscriber check)
        # (mcap: python -m trolley_env.real.bag_recover reads a killed run's MCAP file record by record)
        # (rosbags <0.12: trolley_env.real.bag_storage builds on its MCAP writer's module, storage_mcap, whose
        # names are not public API; the recording tests pass with 0.11.3 and 0.11.9)
        "real": ["eclipse-zenoh>=1.5", "rosbags>=0.11.3,<0.12", "xxhash>=3.0", "mcap>=1.2.1"],
        # evaluation sweeps on Ray (trolley_env.evaluation.sweep); in "test" too
        "scale": ["ray[default]>=2.40"],
        # the documentation site (mkdocs build --strict; docs/gen_results.py writes its result tables)
        "docs": [
            "mkdocs>=1.6",
            "mkdocs-material>=9.5",
            "mkdocstrings[python]>=1.0",
            "griffe-sphinx>=0.3",  # renders the "#:" comments of config fields in the API reference
            "pymdown-extensions>=10.0",
        ],
        "test": [
            "pytest>=7",
            "pytest-timeout>=2",
            "psutil>=5",
            "osqp>=1.0",  # the tests build its solver with the algebra argument
            "stable-baselines3>=2.6",
            "tensorboard>=2.10",
            "ray[default]>=2.40",  # 2.9 imports pkg_resources, which setuptools no longer has
            "eclipse-zenoh>=1.5",
            "rosbags>=0.11.3,<0.12",
            "xxhash>=3.0",  # rmw_zenoh's GIDs (trolley_env.real.wire.entity_gid)
            # reading the --record bags back without ROS (tests/test_recording.py)
            "mcap>=1.2.1",  # 1.1 installs a top-level "tests" package over this one's
            "mcap-ros2-support>=0.5.5",  # the same up to 0.5.3
        ],
    },
)
