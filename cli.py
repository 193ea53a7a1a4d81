from shbake.cli import main
raise SystemExit(main())
