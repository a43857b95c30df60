/* ftoc_controller.h: the configured controller of scenario "@SCENARIO@", written by
 * `ftoc codegen` (@PROVENANCE@).  The API is documented in ftoc's docs/realtime.md.
 *
 *   static ftoc_state ctrl;                    (a complete type: static allocation)
 *   ftoc_reset(&ctrl, q0);                     (q0: the measured initial position)
 *   every FTOC_TS seconds:
 *       status = ftoc_step(&ctrl, t, q, qd, u);   (qd: NULL for output feedback)
 *       status >= FTOC_ERR_INPUT: do not apply u (it is zero); go to a safe state
 */
#ifndef FTOC_CONTROLLER_H
#define FTOC_CONTROLLER_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* the number of joints, and the sample period at which ftoc_step must be called (s) */
#define FTOC_N @N@
#define FTOC_TS @TS@
/* the computation delay in samples: ftoc_step returns the command computed FTOC_DELAY calls
 * earlier (zero for the first FTOC_DELAY calls) */
#define FTOC_DELAY @DELAY@
/* 1 if ftoc_step reads the measured velocity qd (a full-state law), 0 if it may be NULL */
#define FTOC_NEEDS_VELOCITY @NEEDS_VELOCITY@
/* the law: "@LAW_NAME@"; the robot: "@ROBOT_NAME@" */
#define FTOC_LAW "@LAW_NAME@"
#define FTOC_PRECISION "@PRECISION@"

/* the floating-point type of every argument and state */
typedef @REAL@ ftoc_real;

/* status codes of ftoc_step */
#define FTOC_OK 0            /* the command is valid */
#define FTOC_GUARDED 1       /* valid; the guard kept at least one error inside its bounds
                                (the error reached its guard band: counted, not an error) */
#define FTOC_ERR_INPUT 2     /* t, q or qd non-finite, or qd NULL for a full-state law: u is
                                zero and the state is unchanged (the call did not count) */
#define FTOC_ERR_NONFINITE 3 /* the command or the observer state became non-finite */
#define FTOC_ERR_SINGULAR 4  /* the nominal mass matrix was not positive definite */
#define FTOC_ERR_RESET 5     /* the state was never reset (ftoc_reset) */
/* after FTOC_ERR_NONFINITE or FTOC_ERR_SINGULAR every call returns the same status with a
 * zero command until ftoc_reset: the controller has failed */

/* the nominal robot model's buffers (M0, C0, G0 and the solver's scratch) */
typedef struct ftoc_model_work {
@MODEL_FIELDS@
} ftoc_model_work;

/* the controller's complete state: allocate it statically (or on the stack), call
 * ftoc_reset, then ftoc_step once per sample.  The fields marked "read" may be read between
 * calls; the others are scratch without meaning between calls.  Never write any field. */
struct ftoc_state {
@STATE_FIELDS@
};
typedef struct ftoc_state ftoc_state;

/* sizeof(ftoc_state) */
size_t ftoc_state_size(void);
/* start from the measured position q0 (rad or m): observer at (q0, 0, 0), commands zero */
void ftoc_reset(ftoc_state *s, const ftoc_real q0[FTOC_N]);
/* one sample at time t (s) with the measurement q (and qd for a full-state law, else NULL):
 * writes into u the command (N.m) to apply until the next call; returns a status code */
int ftoc_step(ftoc_state *s, ftoc_real t, const ftoc_real q[FTOC_N],
              const ftoc_real qd[FTOC_N], ftoc_real u[FTOC_N]);
/* a one-line description of a status code */
const char *ftoc_status_string(int status);

/* helpers: the desired position xd(t), and the nominal model's forward dynamics
 * qdd = M0^-1 (tau - C0 qd - G0) (FTOC_ERR_SINGULAR if M0 is not positive definite;
 * example_main.c's stub plant) */
void ftoc_reference(ftoc_real t, ftoc_real xd[FTOC_N]);
int ftoc_nominal_acceleration(ftoc_model_work *w, const ftoc_real q[FTOC_N],
                              const ftoc_real qd[FTOC_N], const ftoc_real tau[FTOC_N],
                              ftoc_real qdd[FTOC_N]);

#ifdef __cplusplus
}
#endif

#endif /* FTOC_CONTROLLER_H */
