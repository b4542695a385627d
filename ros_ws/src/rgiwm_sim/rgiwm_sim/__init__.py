"""rgiwm_sim: the plant simulator of the two rear RG-IWMs (physics core and ROS 2 node)."""

__all__ = ['plant']
