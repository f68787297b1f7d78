"""The mass-curriculum service: its pure rules (`rules`) and their bus shell (`service`).

Imports `shared` and `services.common`.
"""
