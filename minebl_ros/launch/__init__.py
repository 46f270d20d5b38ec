"""Process orchestration: start the node processes (pipeline), keep them up (supervisor, warm spares)
and run them over DDS against a bag or the simulator from this process (live runs).

Above the nodes in the layers (core < sim/bag/sources < ros < nodes < launch < the CLIs): nothing
below imports it. Not to be confused with ``launch/minebl.launch.py``, the ros2 launch file.
"""
