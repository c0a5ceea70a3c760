"""Checks for the exercises: `offline-rl check N` runs `offline_rl.course.checks.exN.check`."""
