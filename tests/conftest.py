import os
import signal

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

# "ci" keeps CI well inside its time limit; "dev" (the local default) searches harder.
settings.register_profile("ci", max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

# The Ctrl-C tests send SIGINT to this process or to children. A runner started in the background
# of a shell without job control (`cmd &`, nohup) inherits SIGINT as *ignored*, and Python then
# installs no KeyboardInterrupt handler (nor do children, which inherit the ignored disposition):
# those tests would run their long calls to the end. Restore Python's default handler here.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
