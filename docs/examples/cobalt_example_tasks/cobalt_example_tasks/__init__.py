"""An example task package for Cobalt (docs/tasks.md)."""
