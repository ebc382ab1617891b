/* The master's side of one scan's exchange with an FMI 2.0 co-simulation FMU, one call from Python
 * per direction (fmu/target.py): every ctypes call costs about 0.3 us, and a scan made five of them
 * (set, step, three gets) around a 1 us fmi2DoStep.
 *
 * Only the FMU's own fmi2 functions are called, through the pointers the importer (fmpy) resolved
 * from the FMU's library: this is an FMI master's loop written in C, not a way into the model.
 * No state of its own: everything is in the Exchange the caller owns.
 */
#include <stddef.h>

/* FMI 2.0 types (fmi2TypesPlatform.h, fmi2FunctionTypes.h): the enum fmi2Status is an int. */
typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status;
typedef fmi2Status SetReal(fmi2Component, const fmi2ValueReference[], size_t, const double[]);
typedef fmi2Status SetInt(fmi2Component, const fmi2ValueReference[], size_t, const int[]);
typedef fmi2Status GetReal(fmi2Component, const fmi2ValueReference[], size_t, double[]);
typedef fmi2Status GetInt(fmi2Component, const fmi2ValueReference[], size_t, int[]);
typedef fmi2Status DoStep(fmi2Component, double, double, int);

typedef struct {
    const fmi2ValueReference *vr;
    size_t n;
    void *values; /* double[n] or int[n] (fmi2Integer and fmi2Boolean are int) */
} Block;

/* Field order is the ctypes Structure's in fmu/target.py. */
typedef struct {
    fmi2Component component;
    SetReal *set_real;
    SetInt *set_integer;
    SetInt *set_boolean;
    DoStep *do_step;
    GetReal *get_real;
    GetInt *get_integer;
    GetInt *get_boolean;
    Block in_real, in_int, in_bool, out_real, out_int, out_bool;
    int send_int;  /* set the Integer inputs too (the caller sets it when they changed) */
    int send_bool; /* and the Boolean ones */
    double t;      /* the step's start, master time */
    double dt;     /* the communication step */
    int status;    /* the failing call's fmi2Status */
} Exchange;

enum { EXCHANGE_OK = 0, EXCHANGE_SET_FAILED = 1, EXCHANGE_STEP_FAILED = 2, EXCHANGE_GET_FAILED = 3 };

/* The inputs: Real always, Integer and Boolean when flagged. */
int exchange_set(Exchange *x)
{
    fmi2Status s = x->set_real(x->component, x->in_real.vr, x->in_real.n, (const double *)x->in_real.values);
    if (!s && x->send_int)
        s = x->set_integer(x->component, x->in_int.vr, x->in_int.n, (const int *)x->in_int.values);
    if (!s && x->send_bool)
        s = x->set_boolean(x->component, x->in_bool.vr, x->in_bool.n, (const int *)x->in_bool.values);
    x->status = s;
    return s ? EXCHANGE_SET_FAILED : EXCHANGE_OK;
}

/* The outputs of every type. */
int exchange_get(Exchange *x)
{
    fmi2Status s = x->get_real(x->component, x->out_real.vr, x->out_real.n, (double *)x->out_real.values);
    if (!s)
        s = x->get_integer(x->component, x->out_int.vr, x->out_int.n, (int *)x->out_int.values);
    if (!s)
        s = x->get_boolean(x->component, x->out_bool.vr, x->out_bool.n, (int *)x->out_bool.values);
    x->status = s;
    return s ? EXCHANGE_GET_FAILED : EXCHANGE_OK;
}

/* fmi2DoStep from t over dt (a new communication point), then the outputs. */
int exchange_step(Exchange *x)
{
    fmi2Status s = x->do_step(x->component, x->t, x->dt, 1);
    if (s) {
        x->status = s;
        return EXCHANGE_STEP_FAILED;
    }
    return exchange_get(x);
}
