"""FlowVLA: Visual Chain of Thought (v_t -> f_t -> v_{t+1}) world model and policy.

``config`` (named sizes, open choices), ``vocab`` (the shared vocabulary), ``sequence``
(the builder and loss masks of the four modes), ``model`` (HF Llama backbone),
``dataset`` (tokenised HDF5 demos), ``train`` (stages 1 and 2), ``policy`` (the agent).
"""
