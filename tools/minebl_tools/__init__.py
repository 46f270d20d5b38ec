"""MineBL-ROS tooling: benchmarks (`make bench`) and training (`make train`); not installed with the nodes."""
