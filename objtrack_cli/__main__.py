from objtrack_cli.entry import main

main()
