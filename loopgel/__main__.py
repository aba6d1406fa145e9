from loopgel.cli.main import entry

entry()
