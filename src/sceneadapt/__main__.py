from sceneadapt.cli import main

raise SystemExit(main())
