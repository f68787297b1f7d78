"""The bus layer: message schema (messages), key expressions (keys), buses (bus), metrics."""
