"""Real recordings in: ROS 1 bags, ROS 2 bags (sqlite3, MCAP) and MCAP files to site folders, and back (export-bag)."""
