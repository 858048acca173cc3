from tsac_lite.cli import main

raise SystemExit(main())
