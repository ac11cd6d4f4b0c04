"""The subcommands of ``wb-ocp``: one module each, registered here."""

from . import cmd_cycle, cmd_demo, cmd_export, cmd_identify, cmd_sensitivity, cmd_simulate, cmd_solve, cmd_sweep

REGISTRY = [cmd_solve.register, cmd_cycle.register, cmd_simulate.register, cmd_export.register, cmd_demo.register,
            cmd_sweep.register, cmd_sensitivity.register, cmd_identify.register]
