"""``python -m spine_control.recording recover BAG``: :func:`.recovery.main`."""

from spine_control.recording.recovery import main

raise SystemExit(main())
