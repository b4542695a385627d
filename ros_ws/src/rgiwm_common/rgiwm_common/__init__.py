"""Shared by every rgiwm package: the validating reader of ROS-convention parameter files."""

from rgiwm_common.params import (ParameterError, build_dataclass, check_bounds, flatten,
                                 read_ros_parameters)

__all__ = ['ParameterError', 'read_ros_parameters', 'build_dataclass', 'flatten', 'check_bounds']
