from sceneadapt.commands import main

raise SystemExit(main())
