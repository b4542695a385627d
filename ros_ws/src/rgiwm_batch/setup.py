from glob import glob

from setuptools import find_packages, setup

package_name = 'rgiwm_batch'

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
    description='In-process closed loop (numba, many parameter sets) and robustness sweeps.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sweep=rgiwm_batch.sweep:main',
            'tune=rgiwm_batch.tune:main',
        ],
    },
)
