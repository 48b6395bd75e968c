"""Install his_control as an ament_python package (colcon) or into a plain virtual env (pip)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'his_control'

# One console script per node, named as the node; then the offline tools.
NODES = {
    'sim_rig': 'his_control.ros.sim_rig:main',
    'lvdt_driver': 'his_control.ros.lvdt_driver:main',
    'roll_estimator': 'his_control.ros.roll_estimator:main',
    'lqr_controller': 'his_control.ros.lqr_controller:main',
    'fvi_sweep': 'his_control.ros.fvi_sweep:main',
    'motor_drive': 'his_control.ros.motor_drive:main',   # the real rig's motor drive
    'pressure_sensors': 'his_control.ros.pressure_sensors:main',   # the real rig's P1, P2
    'roll_actuator': 'his_control.ros.roll_actuator:main',   # the real rig's roll actuator
    'mcap_recorder': 'his_control.ros.mcap_recorder:main',
    'bag_player': 'his_control.ros.bag_player:main',
    'control_loop': 'his_control.ros.control_loop:main',   # the loop's nodes in one process
    'live_view': 'his_control.ros.live_view:main',   # the live graph in Foxglove / Lichtblick
}
TOOLS = {
    'his_experiment': 'his_control.orchestration.experiment:entry',
    'his_lqr_design': 'his_control.analysis.lqr_design:main',
    'his_fvi_analyze': 'his_control.analysis.fvi_report:main',
    'his_drop_report': 'his_control.analysis.drop_report:main',
    'his_lvdt_calibrate': 'his_control.analysis.lvdt_calibrate:main',
    'his_model_promote': 'his_control.analysis.model_promote:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/config/models', glob('config/models/*.yaml')),
        ('share/' + PACKAGE + '/config/drives', glob('config/drives/*.eds')),
        ('share/' + PACKAGE + '/config/foxglove', glob('config/foxglove/*.json')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='his_control maintainers',
    maintainer_email='maintainers@users.noreply.hiscontrol.example',
    description='Active HIS half-car rig: simulation, estimation, LQR, identification, recording.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in {**NODES, **TOOLS}.items()],
    },
)
