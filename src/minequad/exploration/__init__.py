"""Autonomous exploration of one robot (paper Sec. III-A, IV): tunnel detection on the LiDAR's depth
panorama, bearing tracks (EKF), exploration and turn-sequence behaviours, return to base over the
mapper's topological graph, and the mission state machine."""
