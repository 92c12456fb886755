"""Packaging for bathy_fix (ament_python).

Works for both routes:

* ``pip install .`` (what ``make venv`` does): builds a wheel; console scripts go to the
  environment's ``bin/``; the data files below go under ``sys.prefix`` (so ``.venv/share/...``),
  which is what makes ``ament_index_python`` find the package with ``AMENT_PREFIX_PATH=.venv``.
* ``colcon build``: runs ``setup.py install`` with the ``[install]`` section of setup.cfg, so
  the console scripts go to ``<install>/bathy_fix/lib/bathy_fix/`` for ``ros2 run``.
"""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'bathy_fix'


def _files(pattern):
    """Regular files matching ``pattern`` (relative to this file); empty if none exist yet."""
    here = os.path.dirname(os.path.abspath(__file__))
    return sorted(
        os.path.relpath(p, here)
        for p in glob(os.path.join(here, pattern))
        if os.path.isfile(p)
    )


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'test*']),
    # message definitions that rosbags registers (bathy_fix.bag.types.MSG_DIR)
    package_data={package_name: ['bag/msg/*/msg/*.msg']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', _files('config/*.yaml')),
        ('share/' + package_name + '/maps', _files('maps/*')),
        ('share/' + package_name + '/launch', _files('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bathy_fix team',
    maintainer_email='bathy_fix@example.com',
    description='Bathymetric position fixes (ML estimate + CRLB) and EKF for AUVs, ROS 2 Jazzy.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [
            'bathy_fix = bathy_fix.cli:main',
            'fix_node = bathy_fix.ros.fix_node:main',
            'ekf_node = bathy_fix.ros.ekf_node:main',
            'sim_node = bathy_fix.ros.sim_node:main',
        ],
    },
)
