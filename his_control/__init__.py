"""his_control: active HIS half-car rig nodes, models, identification and recording."""

__version__ = '0.1.0'
