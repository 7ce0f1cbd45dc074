"""What the project reads from outside (lab configs, team-bus messages, camera messages) is checked field by
field by the readers of :mod:`rhlf.schema.fields`, so every error names the field's path and what is wrong."""
