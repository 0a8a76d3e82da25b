"""``padland up``: the docker-compose.yml services as local processes, and the landing summary.

Core: :mod:`.compose` (reading the compose file), :mod:`.summary` (the landing's numbers).
Shell: :mod:`.up`.
"""
