from nomj.cli import main

raise SystemExit(main())
