from glob import glob

from setuptools import find_packages, setup

package_name = 'rgiwm_can_bridge'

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
    description=('Encoder/inverter CAN bridge of the two rear RG-IWMs (python-can, DBC codec via '
                 'cantools) with a command watchdog that ends every fault in zero torque.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'can_bridge_node=rgiwm_can_bridge.node:main',
            'estop=rgiwm_can_bridge.estop:main',
        ],
    },
)
