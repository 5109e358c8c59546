"""Package layout for setuptools (the metadata is in pyproject.toml).

``models/``, ``scenarios/`` and ``campaigns/`` stay at the top level of the repository and are mapped into
the package as ``qsim/_data/{models,scenarios,campaigns}`` (package data, read by :mod:`qsim._resources`
through importlib.resources), so a wheel carries them. ``campaigns/figures/`` (the README's images) stays
out. The packages are found at build time, so a new subpackage of ``qsim`` or ``viz`` needs no edit here.
"""

from setuptools import find_packages, setup

DATA = {"models": ["*.xml"], "scenarios": ["*.py"], "campaigns": ["*.toml", "*.py"]}  # campaigns: specs, scripts they name

packages = find_packages(include=["qsim", "qsim.*", "viz", "viz.*"])
package_dir = {"": "."}
package_data = {}
for folder, patterns in DATA.items():
    name = f"qsim._data.{folder}"
    packages.append(name)
    package_dir[name] = folder
    package_data[name] = patterns

setup(packages=packages, package_dir=package_dir, package_data=package_data)
