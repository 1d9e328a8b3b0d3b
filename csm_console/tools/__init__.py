"""The command line and the tools around the console: ``cli`` (``csm-console``), the
replay server, the console, Dynamixel and fault benchmarks, the settings reference, and
the sweep (``sweep``: its spec, plan, runner, dataset and report in one package).

Rule: the top layer; it may import the console service and the controller, and nothing
below imports it (import-linter layers contract).
"""
