from servo_pendulum.cli import main

raise SystemExit(main())
