"""Build settings that pyproject.toml cannot express: the repository's top-level data/ ships inside the package.

data/ (the shipped models and the embedded sample) stays at the top of the
repository; the wheel maps it to fishnb/data, where fishnb.resources finds it
with importlib.resources.
"""

from setuptools import find_namespace_packages, setup

# Namespace packages too: fishnb/stereo has no __init__.py.
packages = find_namespace_packages(include=["fishnb", "fishnb.*"], exclude=["*__pycache__*", "*opencv-python-placeholder*"])
setup(packages=[*packages, "fishnb.data"], package_dir={"fishnb.data": "data"})
