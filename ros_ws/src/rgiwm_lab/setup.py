from glob import glob

from setuptools import find_packages, setup

package_name = 'rgiwm_lab'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rgiwm developers',
    maintainer_email='rgiwm@vehicle-motion-lab.org',
    description=('The car side of the lab: the fake car over CAN (real time and lockstep), its '
                 'fault injection, and the lab car (fake car + ground truth on ROS).'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'fake_car=rgiwm_lab.fake_car:main',
            'lab_car=rgiwm_lab.lab_car:main',
        ],
    },
)
