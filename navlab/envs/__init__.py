"""Environments and their data builders: ``atari`` (ALE play data), and one subpackage per world."""
