from setuptools import find_packages, setup

package_name = 'rgiwm_launch'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rgiwm developers',
    maintainer_email='rgiwm@vehicle-motion-lab.org',
    description=('The one graph launcher of rgiwm: the sim, lab and car backends, their checks, '
                 'supervision and exit codes.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'rgiwm_launch=rgiwm_launch.cli:main',
        ],
    },
)
