"""The basestation: the operator's view built from its own copy of the distributed database.

``view.Basestation(db, mine_meta)`` -> ``.snapshot()`` (per robot: keyframes at their newest poses,
pose graph, placed artifact reports, Bluetooth reports, status), ``.cloud(robot_view)`` (global cloud),
``.ack_shown(snapshot)``; ``scoring.score`` (SubT rule); ``render.Recorder`` (Rerun);
``node.BasestationNode`` (the thin node in a team run). ``minequad basestation`` renders a snapshot.
"""
