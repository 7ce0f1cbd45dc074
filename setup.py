"""Package layout that pyproject.toml alone cannot say.

The command-line programs live in the folder ``tools/`` but are installed as the
package ``aria_tools``, so that no top-level import package called plain ``tools``
lands in site-packages.
"""
from setuptools import find_namespace_packages, setup

setup(
    packages=find_namespace_packages(include=["aria_link", "aria_link.*", "rhlf", "rhlf.*"]) + ["aria_tools"],
    package_dir={"aria_tools": "tools"},
)
