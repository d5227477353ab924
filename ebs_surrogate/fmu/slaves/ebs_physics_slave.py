# Entry script of an ebs-surrogate physics FMU; kept tiny on purpose (slave_base.entry_class).
RUNTIME = "ebs_runtime"
EbsPhysicsSlave = __import__(RUNTIME + ".slave_base").slave_base.entry_class(globals(), 1)
