from facemocap.cli import main

raise SystemExit(main())
