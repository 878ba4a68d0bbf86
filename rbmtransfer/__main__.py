from rbmtransfer.cli import entry

entry()
