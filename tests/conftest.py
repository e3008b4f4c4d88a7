"""Test-wide setup: the shared helpers beside this file (``tests_support``, ``faults_support``,
``agent_procs``, ``agent_parent_stub``) are importable from every test folder.

pytest puts the folder of the first ``conftest.py`` it meets on ``sys.path`` (its default
``prepend`` import mode); this file is that conftest for ``tests/``.
"""
