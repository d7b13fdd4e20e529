from objtrack_cli.cli import main

main()
