"""``python -m spine_hw_bridge.mcu_emulator``: the ``mcu_emulator`` executable."""

from spine_hw_bridge.mcu_emulator.cli import main

if __name__ == '__main__':
    raise SystemExit(main())
