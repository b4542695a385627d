"""rgiwm's graph launcher: one definition of which processes a run starts and how.

Core modules (no ROS import): ``cliargs`` (command-line values), ``graph`` (process tables of
the backends, expected publishers), ``checks`` (cross-file start-up checks), ``domain`` (a ROS
domain ID per run), ``policy`` (foreign publishers, exit codes), ``runner`` (supervision of the
processes through a GraphView). ROS side: ``watcher`` (the launcher's own node, graph queries
only). Entry point: ``cli`` (``rgiwm_launch``, ``python -m rgiwm_launch``).
"""
