from glob import glob

from setuptools import find_packages, setup

package_name = 'rgiwm_control'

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
    description=('Joint-torque controller per rear wheel (load-side encoder), the conventional '
                 'motor-torque baseline and the torque-reference generator.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller_node=rgiwm_control.nodes:controller_main',
            'reference_node=rgiwm_control.nodes:reference_main',
        ],
    },
)
