"""Python package of ndt2d_mapping; catkin_python_setup() reads this file."""
from setuptools import setup

try:  # inside a catkin build
    from catkin_pkg.python_setup import generate_distutils_setup

    kwargs = generate_distutils_setup(packages=["ndt2d_mapping", "ndt2d_mapping.ndt", "ndt2d_mapping.slam", "ndt2d_mapping.sim", "ndt2d_mapping.nodes", "ndt2d_mapping.commands"],
                                      package_dir={"": "src"})
except ImportError:  # plain `pip install -e .`
    kwargs = dict(name="ndt2d_mapping", version="0.1.0",
                  packages=["ndt2d_mapping", "ndt2d_mapping.ndt", "ndt2d_mapping.slam", "ndt2d_mapping.sim", "ndt2d_mapping.nodes", "ndt2d_mapping.commands"],
                  package_dir={"": "src"})

setup(**kwargs)
