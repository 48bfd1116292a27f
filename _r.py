import time, sys
from editmp.demos import generate_demos
d, st = generate_demos('avoid', 40, 'high', seed=3)
print(sys.argv[1], st.demos_per_second)
