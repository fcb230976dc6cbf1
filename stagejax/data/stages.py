"""Ordered stage phrases per LIBERO-10 task, in the study's style (its Table 1).

A stage is one subgoal: "Pick up X" (approach, grasp, lift) ends with X held; "Place X ..."
(transport, place, release) ends with X at its goal. K_tau <= K_MAX for every task and the
largest K_tau is exactly K_MAX = 6, as in the study. These are the canonical phrases used at
rollout; a demo's annotation may list the same phrases in another order where the
instruction allows it.
"""

K_MAX = 6

STAGE_PHRASES: tuple[tuple[str, ...], ...] = (
    # 0 put both the alphabet soup and the tomato sauce in the basket
    ("Pick up the alphabet soup", "Place the alphabet soup in the basket",
     "Pick up the tomato sauce", "Place the tomato sauce in the basket", "Retract arms"),
    # 1 put both the cream cheese box and the butter in the basket
    ("Pick up the cream cheese box", "Place the cream cheese box in the basket",
     "Pick up the butter", "Place the butter in the basket", "Retract arms"),
    # 2 turn on the stove and put the moka pot on it
    ("Press the stove button", "Pick up the moka pot", "Place the moka pot on the stove",
     "Retract arms"),
    # 3 put the black bowl in the bottom drawer of the cabinet and close it
    ("Pick up the black bowl", "Place the black bowl in the bottom drawer",
     "Close the bottom drawer", "Retract arms"),
    # 4 put the white mug on the left plate and put the yellow and white mug on the right plate
    ("Pick up the white mug", "Place the white mug on the left plate",
     "Pick up the yellow and white mug", "Place the yellow and white mug on the right plate",
     "Retract arms"),
    # 5 pick up the book and place it in the back compartment of the caddy
    ("Pick up the book", "Place the book in the back compartment of the caddy", "Retract arms"),
    # 6 put the white mug on the plate and put the chocolate pudding to the right of the plate
    ("Pick up the white mug", "Place the white mug on the plate",
     "Pick up the chocolate pudding", "Place the chocolate pudding to the right of the plate",
     "Retract arms"),
    # 7 put both the alphabet soup and the cream cheese box in the basket
    ("Pick up the alphabet soup", "Place the alphabet soup in the basket",
     "Pick up the cream cheese box", "Place the cream cheese box in the basket", "Retract arms"),
    # 8 put both moka pots on the stove
    ("Pick up the left moka pot", "Place the left moka pot on the stove",
     "Pick up the right moka pot", "Place the right moka pot on the stove", "Retract arms"),
    # 9 put the yellow and white mug in the microwave and close it
    ("Pick up the yellow and white mug", "Place the mug in the microwave",
     "Withdraw the gripper from the microwave", "Move behind the microwave door",
     "Push the microwave door closed", "Retract arms"),
)

NUM_STAGES: tuple[int, ...] = tuple(len(p) for p in STAGE_PHRASES)

assert max(NUM_STAGES) == K_MAX and all(1 <= k <= K_MAX for k in NUM_STAGES)
