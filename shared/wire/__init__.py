"""The bus layer: message schema (messages), key expressions (keys), buses (bus), metrics.

Imports no other part of `shared`: what travels is bytes and plain types.
"""
