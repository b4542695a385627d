"""rgiwm_control: joint-torque controller, conventional baseline, torque-reference generator."""

__all__ = ['design', 'law', 'reference']
