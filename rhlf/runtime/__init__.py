"""The formation runtime: robot agents, the group server, the team bus, the demo and lab configurations.

This is the only part of ``rhlf`` that imports ``aria_link`` (the math modules never do). Entry points:
:func:`rhlf.runtime.demo.run_demo` (``rhlf demo``), :func:`rhlf.runtime.lab.run_lab` with
:func:`rhlf.runtime.config.load_lab_config` (``rhlf run CONFIG.toml``), and the building blocks
:class:`rhlf.runtime.agent.RobotAgent`, :class:`rhlf.runtime.server.GroupServer`,
:class:`rhlf.runtime.bus.InProcessBus`, :class:`rhlf.runtime.zenoh_bus.ZenohBus` and
:class:`rhlf.runtime.emulated.EmulatedTeam`. See the README section "Formation runtime".
"""
