"""Shared by every rgiwm package: the validating reader of ROS-convention parameter files, and
the argument types and error handling of the command-line tools (:mod:`rgiwm_common.cli`)."""

from rgiwm_common.params import (MAX_DEPTH, MAX_FILE_BYTES, MAX_NODES, ParameterError,
                                 build_dataclass, check_bounds, flatten, read_ros_parameters,
                                 read_yaml, short_repr, WHEELS)

__all__ = ['ParameterError', 'read_ros_parameters', 'read_yaml', 'build_dataclass', 'flatten',
           'check_bounds', 'short_repr', 'MAX_FILE_BYTES', 'MAX_DEPTH', 'MAX_NODES', 'WHEELS']
