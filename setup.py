"""Build configuration that pyproject.toml cannot state: the repository's ``policies/`` folder
ships inside the wheel as ``mav_sat/policies/`` (package data of ``mav_sat``), so an installed
``mav-sat demo`` finds its policy, while the checkout keeps ``policies/`` where the README,
tools and tests name it (``mav_sat.shipped`` looks in both places). Everything else is in
pyproject.toml.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["mav_sat*"]), "mav_sat.policies", "mav_sat.policies.beyond"],
    package_dir={"mav_sat.policies": "policies"},
    package_data={"mav_sat.policies": ["*.npz"], "mav_sat.policies.beyond": ["*.npz"]},
)
