from glob import glob

from setuptools import find_packages, setup

package_name = 'rgiwm_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.dbc')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rgiwm developers',
    maintainer_email='rgiwm@vehicle-motion-lab.org',
    description=('Plant simulator of the two rear RG-IWMs (two-inertia system with deadzone '
                 'backlash), the half-car and the magic-formula tyre, as a lockstep or '
                 'real-time ROS 2 node.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node=rgiwm_sim.node:main',
        ],
    },
)
