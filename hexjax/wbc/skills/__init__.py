"""Whole-body controller skills: stand and walk (reference tracking) and half-kneel (AMP).

``registry`` maps a skill name to its env class and default configs; ``command`` is the one
command interface every skill takes.
"""
