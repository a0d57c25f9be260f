"""ament_python package ``pwl_identifier`` (packages ``pwl_identifier`` and ``pwl_sim``)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'pwl_identifier'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    # ROS 2 itself (rclpy, message packages) comes from the ROS install or from
    # requirements.txt (PyPI wheels); it is deliberately not listed here.
    install_requires=[
        'setuptools',
        'numpy',
        'scipy',
        'PyYAML',
        'mcap>=1.1',          # the bag writer; the reader is this package's own
        'zstandard',          # zstd chunks (the default compression)
        'lz4',                # lz4 chunks
        'threadpoolctl',
    ],
    extras_require={
        'plot': ['matplotlib'],
        # mcap-ros2-support: the independent reader the tests check the bags with
        'test': ['pytest', 'hypothesis', 'mcap-ros2-support>=0.5'],
        'dask': ['dask[distributed]'],
    },
    zip_safe=True,
    maintainer='pwl_identifier maintainers',
    maintainer_email='maintainers@pwl-identifier.invalid',
    description='Two-step identification of piecewise-linear mechanical systems, online and '
                'offline.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'pwl_identifier_node = pwl_identifier.ros.identifier_node:main',
            'pwl_sim_node = pwl_sim.sim_node:main',
            'pwl_simulate = pwl_sim.cli:main',
            'pwl_identify = pwl_identifier.cli.identify:main',
            'pwl_fleet = pwl_identifier.cli.fleet:main',
            'pwl_bag = pwl_identifier.cli.bag:main',
            'pwl_demo = pwl_identifier.cli.demo:main',
        ],
    },
)
