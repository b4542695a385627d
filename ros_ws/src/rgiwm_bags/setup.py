from glob import glob

from setuptools import find_packages, setup

package_name = 'rgiwm_bags'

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
    description=('Run recording (rosbag2 MCAP via rosbags), the one definition of every run '
                 'metric, the report and the rerun exporter.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder=rgiwm_bags.recorder:main',
            'report=rgiwm_bags.report:main',
            'rerun_export=rgiwm_bags.rerun_export:main',
            'bag_reindex=rgiwm_bags.bagindex:main',
            'latency_probe=rgiwm_bags.latency_probe:main',
            'can_summary=rgiwm_bags.cansummary:main',
        ],
    },
)
