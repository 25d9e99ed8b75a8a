"""ament_python packaging for colcon on a machine with a full ROS 2 install.

The pip install from the repository root is the embedded default; see README.md.
"""

from setuptools import setup

package_name = "fednpg_agent_node"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name, package_name + ".strategies"],
    package_data={package_name: ["*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),

    ],
    install_requires=["setuptools"],
    zip_safe=True,
    entry_points={"console_scripts": ['fednpg_agent = fednpg_agent_node.node:main', 'fednpg_init = fednpg_agent_node.initial:main']},
)
