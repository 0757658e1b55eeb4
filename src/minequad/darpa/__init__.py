"""DARPA SubT command post: the scoring rules, a surrogate server for simulation and tests, and the
client the basestation submits artifact reports through.

``rules`` (type names both ways, the 5 m rule, the report budget); ``post.CommandPost`` (the game, no
HTTP); ``server.serve`` (the HTTP API on the standard library); ``client.CommandPostClient`` (httpx).
"""
