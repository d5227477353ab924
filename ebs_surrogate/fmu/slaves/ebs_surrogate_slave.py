# Entry script of an ebs-surrogate surrogate FMU; kept tiny on purpose (slave_base.entry_class).
RUNTIME = "ebs_runtime"
EbsSurrogateSlave = __import__(RUNTIME + ".slave_base").slave_base.entry_class(globals(), 0)
