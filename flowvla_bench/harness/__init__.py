"""Evaluation harness: agent interface, runner, result records, tables and leaderboards."""
