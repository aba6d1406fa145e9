from loopgel_cli.main import entry

entry()
