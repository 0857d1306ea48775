"""The user study's analysis: attempts and surveys in; effects, tests, tables, plots out (docs/study.md)."""
