from avgcli.cli.main import main

main()
