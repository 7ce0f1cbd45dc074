"""pyserial URL handlers of the emulator (``emu://NAME``); see :mod:`.protocol_emu`.

:mod:`aria_link.emulator` adds this package to ``serial.protocol_handler_packages`` on import.
"""
