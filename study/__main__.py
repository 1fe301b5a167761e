from study import numerics

numerics.pin()  # first, before anything imports numpy, torch or mujoco (study.numerics)

from study.cli import main  # noqa: E402

raise SystemExit(main())
